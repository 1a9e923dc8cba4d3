"""Offline jobs that turn raw datasets into shards: `python -m data_pipelines.<job>`."""
