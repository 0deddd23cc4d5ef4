"""`ns-train` with the `views` densification window set to a fraction of a pass over the views (CPU or GPU).

`densify-window views` (`stage1/schedule.py`) densifies once per pass over the N training views at
most as often as the paper's interval allows: at 1000 iterations about 11 densifications, against
~160 with `scaled` (every 3 steps). This runs `ns-train` with that window at `--passes F` of a pass
(the interval max(the scaled interval, min(round(F * N), the paper's)), and nothing else changed, to
see how the object's surfels and the offset follow the number of densifications without the
runaway `scaled` gives on unmasked scenes. Every argument after `--passes F` goes to `ns-train`.

  python benchmarks/diag_densify_window.py --passes 0.5 sugar2d-unmasked --data SCENE ...
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.stage1 import model  # noqa: E402


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] != "--passes":
        raise SystemExit("usage: diag_densify_window.py --passes F METHOD [ns-train arguments]")
    passes = float(sys.argv[2])
    if not passes > 0:
        raise SystemExit(f"--passes: expected a positive fraction of a pass, got {sys.argv[2]}")
    schedule = model.scaled_schedule
    model.scaled_schedule = lambda total, paper, views: schedule(total, paper, int(round(views * passes)) if views else 0)
    from nerfstudio.scripts.train import entrypoint

    sys.argv = ["ns-train", *sys.argv[3:]]
    entrypoint()


if __name__ == "__main__":
    main()
