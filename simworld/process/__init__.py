"""The world as a process on the fleet's Zenoh network: its drive node, server and recorder."""
