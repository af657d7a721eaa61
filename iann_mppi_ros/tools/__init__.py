"""Command-line tools behind the umbrella ``iann-mppi`` command."""
