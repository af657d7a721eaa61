"""How well a two-mode student's outcomes fit held-out episodes (its model card's numbers).

On each window's recorded ego future (as ``evaluation``): ADE / FDE [m] of the modes'
expectation (the single future) over all vehicles and the interacting ones, of each mode on
the vehicles whose outcome it is (the simulator's ``veh_yield`` labels: the future under a
yield where the vehicle yielded, under no yield where it did not), and of the nearer mode;
the yield probability's Brier score against the labels beside that of a constant base rate
(the training set's yield share, which a predictor that ignores the scene would say), its
log loss, and a reliability table (probability bins: mean predicted probability, observed
yield share, count).
"""

from __future__ import annotations

import torch

from iann_mppi_ros.core.predictor import ModePrediction
from iann_mppi_ros.predictors.dataset import WindowSet
from iann_mppi_ros.predictors.student import StudentNet
from iann_mppi_ros.predictors.training import agents_of

RELIABILITY_BINS = 10


def _errors(predicted: torch.Tensor, truth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    distance = (predicted[..., :2] - truth[..., :2]).norm(dim=-1)  # [..., H]
    return distance.mean(-1), distance[..., -1]


def _accuracy(ade: torch.Tensor, fde: torch.Tensor, selected: torch.Tensor) -> dict[str, float]:
    count = int(selected.sum())
    if count == 0:
        return {"ade": float("nan"), "fde": float("nan"), "count": 0}
    return {"ade": float(ade[selected].mean()), "fde": float(fde[selected].mean()),
            "count": count}


def mode_outputs(student: StudentNet, windows: WindowSet, batch_size: int = 512,
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(yield_probability [W, N], futures [W, 2 N, H, 4])`` on the recorded ego futures."""
    probabilities, futures = [], []
    student.eval()
    with torch.no_grad():
        for start in range(0, len(windows), batch_size):
            batch = agents_of(windows, torch.arange(start, min(start + batch_size,
                                                                len(windows))))
            encoding = student.encode(batch["agents"], batch["mask"], batch["lane_y"],
                                      batch["lane_width"], windows.dt)
            p, modes = student.decode_modes(encoding, batch["agents"][:, 0, -1],
                                            batch["ego_fut"])
            probabilities.append(p)
            futures.append(modes)
    return torch.cat(probabilities), torch.cat(futures)


def reliability_table(probability: torch.Tensor, label: torch.Tensor,
                      bins: int = RELIABILITY_BINS) -> list[dict[str, float]]:
    """Equal-width probability bins: mean predicted probability, observed share, count (bins
    without a prediction are left out)."""
    which = (probability * bins).long().clamp(max=bins - 1)
    rows = []
    for b in range(bins):
        inside = which == b
        count = int(inside.sum())
        if count:
            rows.append({"low": b / bins, "high": (b + 1) / bins,
                         "predicted": float(probability[inside].mean()),
                         "observed": float(label[inside].float().mean()), "count": count})
    return rows


def mode_report(student: StudentNet, windows: WindowSet, base_rate: float) -> dict:
    """The numbers of the module docstring; ``base_rate`` is the training set's yield share."""
    probability, futures = mode_outputs(student, windows)
    n = probability.shape[1]
    truth, mask = windows["veh_fut"], windows["mask"]
    interacting = windows["interacting"] & mask
    label = windows["veh_yield"].long()
    known = mask & (label >= 0)
    single = _errors(ModePrediction(probability, futures).expectation(), truth)
    under_yield = _errors(futures[:, :n], truth)
    no_yield = _errors(futures[:, n:], truth)
    nearer = (torch.minimum(under_yield[0], no_yield[0]),
              torch.where(under_yield[0] <= no_yield[0], under_yield[1], no_yield[1]))
    own = (torch.where(label == 1, under_yield[0], no_yield[0]),
           torch.where(label == 1, under_yield[1], no_yield[1]))
    report: dict = {
        "expectation": {"all": _accuracy(*single, mask),
                        "interacting": _accuracy(*single, interacting)},
        "own_mode": {"yielded": _accuracy(*own, known & (label == 1)),
                     "did_not_yield": _accuracy(*own, known & (label == 0)),
                     "interacting": _accuracy(*own, known & interacting)},
        "nearer_mode": {"all": _accuracy(*nearer, mask),
                        "interacting": _accuracy(*nearer, interacting)},
    }
    p, y = probability[known], label[known].float()
    if len(y):
        eps = 1e-6
        report["yield_probability"] = {
            "labelled": int(len(y)), "yield_share": float(y.mean()), "base_rate": base_rate,
            "brier": float(((p - y) ** 2).mean()),
            "brier_base_rate": float(((base_rate - y) ** 2).mean()),
            "log_loss": float(-(y * (p + eps).log() + (1 - y) * (1 - p + eps).log()).mean()),
            "reliability": reliability_table(p, y),
        }
        inter = interacting[known]
        if inter.any():
            pi, yi = p[inter], y[inter]
            report["yield_probability"]["interacting"] = {
                "labelled": int(len(yi)), "yield_share": float(yi.mean()),
                "brier": float(((pi - yi) ** 2).mean()),
                "brier_base_rate": float(((base_rate - yi) ** 2).mean())}
    return report
