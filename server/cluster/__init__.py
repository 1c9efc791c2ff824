"""The cluster: realizer nodes that share characters, pawns and blocks over NATS."""
