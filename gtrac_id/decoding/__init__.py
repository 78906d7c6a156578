"""The one decode pipeline: log -> messages -> canonical channels, and its writers."""
