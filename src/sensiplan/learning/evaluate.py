"""Accuracy of the tube network: paper Table I, coverage and the safety offset.

Conventions (all on real, unpadded samples):
* Table I: MAE of the norms, mean_k | ||y_hat_k|| - ||y_k|| | for the groups r_q = (r_x, r_y, r_z)
  [m], u = (u1..u4) and r_u = (r_u1..r_u4) [(rad/s)^2] (the paper's wording). The mean norm of
  the error vector, mean_k ||y_hat_k - y_k|| (never smaller), is reported beside it.
* Safety offset, two rules (`offset_for_rule`), both fitted on the validation set:
  - "percentile": per output, the given percentile (75: the authors' choice) of |y_hat - y|;
  - "coverage": per group (r_q, r_u), the smallest common level p such that the one-sided
    p-quantile of the under-prediction y - y_hat of each output (at least 0) leaves at most
    `max_under` of the validation samples with some output of the group under-estimated
    (`coverage_offset`); u gets the p-quantile of |y_hat - y| with the r_u group's p.
  The estimator adds it to the radii: r_q + o_rq, and r_u + o_ru (it takes u from the closed
  loop, not from the network); the "input interval" coverage below uses r_u + o_ru + o_u (an
  error in the predicted nominal input widens the input interval as much as one in its radius).
* Coverage: the share of samples where the predicted tube is smaller than the exact one,
  - position: some axis i with r_hat_i (+ offset) < r_i;
  - input: some rotor where [u_hat - r_u_hat', u_hat + r_u_hat'] does not contain
    [u - r_u, u + r_u] (r_u_hat' = r_u_hat, or with the offsets above);
  - input radius: some rotor with r_u_hat (+ o_ru) < r_u: what matters to the gru estimator,
    which takes u from its nominal simulation and only the radii from the network;
  - norm: ||r_hat_q|| (+ ||offset||) < ||r_q|| (the quantity drawn in Fig. 3).
"""

from __future__ import annotations

import numpy as np

from sensiplan.learning.gru import R_Q, R_U, GruModel, U, predict_jit

GROUPS = {"r_q": R_Q, "u": U, "r_u": R_U}


def predict_sequences(
    model: GruModel, inputs: np.ndarray, mask: np.ndarray, batch_size: int = 256
) -> np.ndarray:
    """Predictions (N, P, 11) [physical units] for inputs (N, P, 7) from h_0 = 0."""
    import jax.numpy as jnp

    out = []
    n = inputs.shape[0]
    for s in range(0, n, batch_size):
        x = inputs[s:s + batch_size]
        m = mask[s:s + batch_size]
        pad = batch_size - x.shape[0] if n > batch_size else 0
        if pad:  # keep one compiled shape
            x = np.concatenate([x, np.repeat(x[-1:], pad, 0)])
            m = np.concatenate([m, np.repeat(m[-1:], pad, 0)])
        h0 = model.initial_hidden(x.shape[0])
        y, _ = predict_jit(model, jnp.asarray(x, jnp.float32), h0, jnp.asarray(m))
        out.append(np.asarray(y)[: x.shape[0] - pad])
    return np.concatenate(out).astype(np.float64)


def table_one(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray) -> dict[str, dict]:
    """{"r_q": {"mae_of_norms": ..., "mean_error_norm": ...}, "u": ..., "r_u": ...}."""
    p = pred[mask].astype(np.float64)
    y = labels[mask].astype(np.float64)
    result = {}
    for name, cols in GROUPS.items():
        pn = np.linalg.norm(p[:, cols], axis=1)
        yn = np.linalg.norm(y[:, cols], axis=1)
        result[name] = {
            "mae_of_norms": float(np.mean(np.abs(pn - yn))),
            "mean_error_norm": float(np.mean(np.linalg.norm(p[:, cols] - y[:, cols], axis=1))),
            "mean_true_norm": float(np.mean(yn)),
        }
    return result


def safety_offset(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                  percentile: float = 75.0) -> np.ndarray:
    """Per-output percentile of |y_hat - y| over real samples, shape (11,) [output units]."""
    err = np.abs(pred[mask].astype(np.float64) - labels[mask].astype(np.float64))
    return np.percentile(err, percentile, axis=0)


def _group_under_share(under: np.ndarray, offset: np.ndarray) -> float:
    return float(np.mean(np.any(under > offset, axis=1)))


def _quantile_offset(under: np.ndarray, level: float) -> np.ndarray:
    return np.maximum(np.quantile(under, level, axis=0), 0.0)


def coverage_offset(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                    max_under: float = 0.025) -> tuple[np.ndarray, dict]:
    """The "coverage" safety offset (module docstring): (offset (11,), {"levels": {"r_q": p,
    "u": p, "r_u": p}, "under_share": {"r_q": share, "r_u": share}}) on these samples."""
    if not 0.0 < max_under < 1.0:
        raise ValueError(f"max_under must be within (0, 1), got {max_under}")
    p = pred[mask].astype(np.float64)
    y = labels[mask].astype(np.float64)
    offset = np.zeros(p.shape[1])
    levels, shares = {}, {}
    for name, cols in (("r_q", R_Q), ("r_u", R_U)):
        under = y[:, cols] - p[:, cols]
        lo, hi = 1.0 - max_under, 1.0  # at level 1 nothing is under-estimated
        if _group_under_share(under, _quantile_offset(under, lo)) > max_under:
            for _ in range(40):  # bisection on the level (the share falls as it grows)
                mid = 0.5 * (lo + hi)
                if _group_under_share(under, _quantile_offset(under, mid)) > max_under:
                    lo = mid
                else:
                    hi = mid
            level = hi
        else:
            level = lo
        offset[cols] = _quantile_offset(under, level)
        levels[name] = float(level)
        shares[name] = _group_under_share(under, offset[cols])
    levels["u"] = levels["r_u"]
    offset[U] = np.quantile(np.abs(p[:, U] - y[:, U]), levels["u"], axis=0)
    return offset, {"levels": levels, "under_share": shares}


def offset_for_rule(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray, rule: str,
                    percentile: float = 75.0, max_under: float = 0.025) -> tuple[np.ndarray, dict]:
    """(offset (11,), the card's "safety_offset" record) for `rule` "percentile" or "coverage"
    fitted on these (validation) samples."""
    if rule == "percentile":
        offset = safety_offset(pred, labels, mask, percentile)
        record = {"rule": "percentile", "percentile": float(percentile),
                  "description": f"per output, the {percentile:g}th percentile of |y_hat - y| "
                                 "on the validation set"}
    elif rule == "coverage":
        offset, info = coverage_offset(pred, labels, mask, max_under)
        record = {"rule": "coverage", "max_under": float(max_under), **info,
                  "description": "per group (r_q, r_u): the smallest level p whose one-sided "
                                 "p-quantile of the under-prediction y - y_hat (>= 0) per output "
                                 f"leaves <= {100 * max_under:g} % of the validation samples "
                                 "with some output of the group under-estimated; u: the "
                                 "p-quantile of |y_hat - y| with the r_u level"}
    else:
        raise ValueError(f"offset rule must be 'percentile' or 'coverage', got {rule!r}")
    record["values"] = [float(v) for v in offset]
    return offset, record


def per_output_mae(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """{output name: mean |y_hat - y|} over real samples [output units]."""
    from sensiplan.learning.gru import OUTPUT_NAMES

    err = np.abs(pred[mask].astype(np.float64) - labels[mask].astype(np.float64)).mean(axis=0)
    return {name: float(v) for name, v in zip(OUTPUT_NAMES, err, strict=True)}


def shortfall(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray,
              offset: np.ndarray | None) -> dict[str, dict]:
    """Size of the under-estimation where there is one: per group (r_q [m], r_u [(rad/s)^2]),
    the largest per-output shortfall max_i (y_i - y_hat_i - o_i) over the samples where it is
    positive: median, 99th percentile and maximum (None when no sample is under-estimated)."""
    p = pred[mask].astype(np.float64)
    y = labels[mask].astype(np.float64)
    off = np.zeros(p.shape[1]) if offset is None else np.asarray(offset, float)
    result = {}
    for name, cols in (("r_q", R_Q), ("r_u", R_U)):
        gap = np.max(y[:, cols] - p[:, cols] - off[cols], axis=1)
        gap = gap[gap > 0]
        result[name] = (None if gap.size == 0 else
                        {"median": float(np.median(gap)), "p99": float(np.percentile(gap, 99)),
                         "max": float(gap.max()), "samples": int(gap.size)})
    return result


def padded_radii(pred: np.ndarray, offset: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(r_q (..., 3) [m], r_u (..., 4) [(rad/s)^2]) of predictions, with the safety offset added
    when given (see module docstring)."""
    r_q = np.asarray(pred[..., R_Q], dtype=np.float64)
    r_u = np.asarray(pred[..., R_U], dtype=np.float64)
    if offset is not None:
        offset = np.asarray(offset, dtype=np.float64)
        r_q = r_q + offset[R_Q]
        r_u = r_u + offset[R_U] + offset[U]
    return r_q, r_u


def coverage(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray,
             offset: np.ndarray | None = None) -> dict[str, float]:
    """Shares (0..1) of real samples where the predicted tube is smaller than the exact one."""
    p = pred[mask].astype(np.float64)
    y = labels[mask].astype(np.float64)
    r_q, r_u = padded_radii(p, offset)
    under_q = np.any(r_q < y[:, R_Q], axis=1)
    u_hat = p[:, U]
    lo_ok = u_hat - r_u <= y[:, U] - y[:, R_U]
    hi_ok = u_hat + r_u >= y[:, U] + y[:, R_U]
    under_u = ~np.all(lo_ok & hi_ok, axis=1)
    under_norm = np.linalg.norm(r_q, axis=1) < np.linalg.norm(y[:, R_Q], axis=1)
    r_u_only = p[:, R_U] + (0.0 if offset is None else np.asarray(offset, float)[R_U])
    under_ru = np.any(r_u_only < y[:, R_U], axis=1)
    return {
        "position_any_axis_smaller": float(np.mean(under_q)),
        "position_norm_smaller": float(np.mean(under_norm)),
        "input_interval_not_covered": float(np.mean(under_u)),
        "input_radius_any_smaller": float(np.mean(under_ru)),
        "samples": int(p.shape[0]),
    }


def evaluate_split(model: GruModel, inputs: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                   offset: np.ndarray | None) -> dict:
    """Table I row, coverage with and without the offset, for one split."""
    pred = predict_sequences(model, inputs, mask)
    return evaluate_predictions(pred, labels, mask, offset)


def evaluate_predictions(pred: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                         offset: np.ndarray | None) -> dict:
    """`evaluate_split` for given predictions (N, P, 11)."""
    with_offset = coverage(pred, labels, mask, offset) if offset is not None else None
    return {
        "table_one": table_one(pred, labels, mask),
        "per_output_mae": per_output_mae(pred, labels, mask),
        "shortfall_with_offset": None if offset is None else shortfall(pred, labels, mask,
                                                                       offset),
        "coverage_without_offset": coverage(pred, labels, mask, None),
        "coverage_with_offset": with_offset,
        "trajectories": int(pred.shape[0]),
    }
