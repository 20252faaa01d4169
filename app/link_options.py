"""The command line's Zenoh options (`--connect`, `--listen`, `--namespace`, `--zenoh-config`,
`--secure`, `--control`, `--profile`, `--domain`: `app.cli`) as the `bridge.zenoh_client.LinkSpec`
a console or a headless run opens — here, so that `bridge/` knows nothing of argparse."""

from __future__ import annotations

from bridge.zenoh_client import LinkSpec


def link_spec(args) -> LinkSpec:
    """The LinkSpec of `serve`'s or `headless`'s parsed options (an option a sub-command does
    not have takes LinkSpec's default)."""
    return LinkSpec(
        profile=getattr(args, "profile", "ductbot"),
        namespace=args.namespace,
        domain=getattr(args, "domain", 0),
        connect=tuple(args.connect or ()),
        listen=tuple(args.listen or ()),
        config_file=args.zenoh_config,
        control=getattr(args, "control", "onboard"),
        secure_dir=getattr(args, "secure", None),
    )
