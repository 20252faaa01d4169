"""The files an operator writes, read and validated (the schema: `robot_description.schema`):

- `scenario`: what a run simulates (TOML), the packaged scenarios in `app/scenarios/`;
- `paths`: cleaning paths (JSON), named and kept under `runs/paths/`.
"""
