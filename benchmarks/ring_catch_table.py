"""Markdown table of ring-catch rates from `sensiplan optimise rings` result.json files (issue 9).

    .venv/bin/python benchmarks/ring_catch_table.py out/issue9/s*-*/result.json

One row per distribution and arm (rrt-star before; ra-samp before and after A-Optim), one
column per seed: both rings caught [%] with the 95 % Wilson interval; then the pooled rate over
the seeds, the paper's flights (3/10 without A-Optim, 9/10 with it) and the per-ring rates and
median misses pooled over the seeds. A second table gives A-Optim's tip-tube radii and the time
of each run.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

from sensiplan.optimisation.catch import wilson_interval

ROWS = (("rrt-star", "before"), ("ra-samp", "before"), ("ra-samp", "after"))
PAPER = {"rrt-star": (3, 10), "ra-samp": (9, 10)}


def _pct(rate: float, ci: list[float]) -> str:
    return f"{100 * rate:.1f} [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def main(argv: list[str]) -> int:
    if not argv:
        print("ring_catch_table: give result.json files", file=sys.stderr)
        return 2
    runs = defaultdict(dict)  # distribution -> seed -> result
    for name in argv:
        path = Path(name)
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            print(f"ring_catch_table: {name}: cannot read ({exc})", file=sys.stderr)
            return 2
        if result.get("status") != "exact_solution" or not result.get("catch"):
            print(f"ring_catch_table: {name}: status {result.get('status')!r}, skipped")
            continue
        runs[result["distribution"]][int(result["seed"])] = result
    seeds = sorted({s for d in runs.values() for s in d})
    head = " | ".join(f"seed {s}" for s in seeds)
    print(f"| distribution | arm | {head} | pooled | paper | ring 0 / ring 1 pooled | "
          "median miss ring 0 / 1 [mm] |")  # fmt: skip
    print("|---|---|" + "---|" * len(seeds) + "---|---|---|---|")
    for dist in ("gaussian", "mass-only", "box"):
        if dist not in runs:
            continue
        for arm, phase in ROWS:
            cells, hits, total, r0, r1, m0, m1 = [], 0, 0, 0.0, 0.0, [], []
            for seed in seeds:
                res = runs[dist].get(seed)
                cell = (res or {}).get("catch", {}).get(arm, {}).get(phase)
                if cell is None:
                    cells.append("-")
                    continue
                n = int(cell["runs"])
                cells.append(_pct(cell["both"], cell["both_ci95"]))
                hits += round(cell["both"] * n)
                total += n
                r0 += cell["ring_0"] * n
                r1 += cell["ring_1"] * n
                m0.append(cell["miss_m"]["median"][0])
                m1.append(cell["miss_m"]["median"][1])
            if not total:
                continue
            pooled = _pct(hits / total, list(wilson_interval(hits, total)))
            k, n = PAPER[arm]
            paper = _pct(k / n, list(wilson_interval(k, n))) if (arm, phase) != (
                "ra-samp", "before") else "-"  # fmt: skip
            label = {"before": "before A-Optim", "after": "after A-Optim"}[phase]
            arm_text = "RRT* (time-optimal)" if arm == "rrt-star" else f"RA-SAMP, {label}"
            pairs = zip(m0, m1, strict=True)
            misses = ", ".join(f"{1000 * a:.1f} / {1000 * b:.1f}" for a, b in pairs)
            print(f"| {dist} | {arm_text} | {' | '.join(cells)} | {pooled} | {paper} | "
                  f"{100 * r0 / total:.1f} / {100 * r1 / total:.1f} | {misses} |")  # fmt: skip
    print()
    print("| distribution | seed | A-Optim accepted | tip tube ring 0 / 1 before -> after [mm] | "
          "gain scales Kx; Kv; K_R; K_Omega (x, y, z) | A-Optim [s] | total [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for dist in ("gaussian", "mass-only", "box"):
        for seed in seeds:
            res = runs.get(dist, {}).get(seed)
            if res is None:
                continue
            a = res["aoptim"]
            lam0 = " / ".join(f"{1000 * x:.1f}" for x in a["lambda_initial"])
            lam1 = " / ".join(f"{1000 * x:.1f}" for x in a["lambda_final"])
            scales = [f / i for f, i in zip(a["gains_final"], a["gains_initial"], strict=True)]
            groups = "; ".join(
                ", ".join(f"{s:.2f}" for s in scales[3 * g : 3 * g + 3]) for g in range(4)
            )
            print(f"| {dist} | {seed} | {a['accepted']} / {a['iterations']} | {lam0} -> {lam1} | "
                  f"{groups} | {a['time_s']:.1f} | {res['total_time_s']:.0f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
