"""The world as a process on the fleet's Zenoh network: its drive node (``drive``), server
(``server``) and recorder (``recorder``)."""

__all__ = ["drive", "recorder", "server"]
