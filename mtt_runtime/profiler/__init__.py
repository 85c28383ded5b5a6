"""The profiler: FPS, latency per stage and FLOPs of an exported model on this machine, and the
`mtt-bench` command."""
