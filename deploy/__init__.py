"""Deployment to robot laptops: inventory, per-robot bundles, certificates, push, status and stop."""
