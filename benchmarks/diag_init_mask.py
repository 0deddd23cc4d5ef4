"""`ns-train` with the prior-depth initialisation's masks overridden, and nothing else (CPU or GPU).

A scene's masks do several things in a run (the random background, the densification window, the
skipped DBSCAN, the masked normal prior and fusion) and also confine the init's prior-depth samples
to the object. This separates the last one: the run trains as its data says, only the samples the
init draws (`stage1/init.py`) see other masks.

  python benchmarks/diag_init_mask.py --init-mask none  sugar2d-unbiased --data MASKED_SCENE ...
  python benchmarks/diag_init_mask.py --init-mask scene sugar2d-unbiased --data UNMASKED_SCENE ...

`none`: the samples are drawn over the whole image, as without masks. `scene`: they are drawn on
DATA/masks/<image stem>.png (a sugar2d-synth scene writes them even where its frames do not reference
them), at the training images' size. Every argument after `--init-mask MODE` goes to `ns-train`.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sugar2d_method.data import datamanager  # noqa: E402


def overridden(prior_views, mode: str):
    """`Sugar2DDataManager.prior_views` with the views' masks replaced as `mode` says."""

    def views(self):
        found = prior_views(self)
        if mode == "none":
            return [dataclasses.replace(v, mask=None) for v in found]
        data = Path(self.config.data or self.config.dataparser.data)
        out = []
        for view, image in zip(found, self.train_dataset.image_filenames):
            path = data / "masks" / f"{Path(image).stem}.png"
            if not path.is_file():
                raise SystemExit(f"--init-mask scene: no mask {path} for image {Path(image).name}")
            mask = np.asarray(Image.open(path).convert("L")) >= 128
            if mask.shape != view.depth.shape:
                raise SystemExit(f"--init-mask scene: {path} is {mask.shape[1]}x{mask.shape[0]}, the training image "
                                 f"{view.depth.shape[1]}x{view.depth.shape[0]}")
            out.append(dataclasses.replace(view, mask=mask))
        return out

    return views


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] != "--init-mask" or sys.argv[2] not in ("none", "scene"):
        raise SystemExit("usage: diag_init_mask.py --init-mask none|scene METHOD [ns-train arguments]")
    mode = sys.argv[2]
    manager = datamanager.Sugar2DDataManager
    manager.prior_views = overridden(manager.prior_views, mode)
    from nerfstudio.scripts.train import entrypoint

    sys.argv = ["ns-train", *sys.argv[3:]]
    entrypoint()


if __name__ == "__main__":
    main()
