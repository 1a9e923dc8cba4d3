"""Readers for raw sources, the procedural generator, the shard schema and the streaming loader."""
