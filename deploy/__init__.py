"""Deployment to robot laptops: inventory, per-robot bundles, certificates, push, status and stop.

``inventory`` (the fleet file), ``render`` (per-robot bundles), ``certs`` (the fleet's CA and
certificates), ``zenohcfg`` (Zenoh configurations), ``remote`` (push, status, stop over ssh),
``services`` (the router, the Kobuki stop and the fleet view run by ``deploy`` itself) and
``cli`` (the ``deploy`` command).
"""

__all__ = ["certs", "cli", "inventory", "remote", "render", "services", "zenohcfg"]
