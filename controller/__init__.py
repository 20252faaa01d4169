"""Pure control math and reference generation: no threads, no sockets, explicit state in and out.

The RBF adaptive robust controller of the paper (eq. 6–18), its baseline and the references arrive
with issue #3; this package is importable now so that the layout of the project is fixed.
"""
