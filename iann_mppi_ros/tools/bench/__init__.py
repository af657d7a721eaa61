"""Benchmarks: `iann-mppi bench` (the planning step against the pytorch-mppi peer, its sweep over
K, N, H) and `bench-ros` (PredictBatch and lockstep latency over ROS); the shared timers."""
