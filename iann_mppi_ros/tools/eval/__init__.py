"""Closed-loop evaluation (the paper's tables): `iann-mppi eval`, its episodes, results tables,
plots and paired comparisons (`eval-compare`)."""
