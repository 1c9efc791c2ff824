"""Realizer nodes partitioning the characters of one scene over NATS (docs/cluster.md)."""
