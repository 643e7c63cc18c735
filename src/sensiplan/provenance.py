"""Where the running code comes from: the git revision of a source checkout.

Outputs record it beside the package versions (``sensiplan.cli.common.versions``, the dataset
manifest) so that a result can be traced to the code that made it, also between releases.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any


def source_revision() -> dict[str, Any]:
    """``{"git_commit": sha, "uncommitted_files": [...]}`` (the files under src/sensiplan that
    differ from the commit) when sensiplan runs from its own git checkout (this file at
    src/sensiplan/ of the work tree); ``{"git_commit": "unknown"}`` otherwise (an installed
    wheel, no git)."""
    here = Path(__file__).resolve()
    root = here.parents[2]
    # a checkout has this file at src/sensiplan/ of the git work tree; an installed package
    # (site-packages) inside some other git project must not record that project's commit
    if here != root / "src" / "sensiplan" / here.name:
        return {"git_commit": "unknown"}
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"],
                             capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        if Path(top).resolve() != root:
            return {"git_commit": "unknown"}
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "src/sensiplan"], capture_output=True, text=True, timeout=5,
                               check=True).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": "unknown"}
    return {"git_commit": commit,
            "uncommitted_files": sorted(line[3:] for line in dirty if line.strip())}
