"""Benchmarks: the twin's throughput against the physics limit, the log reader's throughput, the
detector's inference latency, and the agreement of the engines (their results are in docs/benchmarks.md)."""
