"""Data: `iann-mppi data` (CommonRoad import of real traffic, the prediction benchmark, log
replay), the simulator's training data and `iann-mppi train`."""
