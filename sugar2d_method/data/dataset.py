"""Dataset serving each image with its prior depth and normal maps (see `priors.py` for the layout)."""

from __future__ import annotations

from typing import Dict, Optional

import cv2
import numpy as np
import torch
from nerfstudio.data.dataparsers.base_dataparser import DataparserOutputs
from nerfstudio.data.datasets.base_dataset import InputDataset

from .priors import PriorFiles, image_stems, load_prior


class Sugar2DDataset(InputDataset):
    """nerfstudio's InputDataset plus `prior_depth` [H,W,1] (in nerfstudio's scaled frame) and
    `prior_normal` [H,W,3] (OpenCV camera frame), and `prior_confidence` [H,W,1] where the scene has
    normal confidences, resized like the image (nearest neighbour).
    Maps already in the undistorted frame are served as stored; the datamanager fits them to the
    undistorted image."""

    def __init__(self, dataparser_outputs: DataparserOutputs, scale_factor: float = 1.0,
                 priors: Optional[PriorFiles] = None) -> None:
        super().__init__(dataparser_outputs, scale_factor)
        self.priors = priors
        self.stems = image_stems(dataparser_outputs.image_filenames)

    def get_metadata(self, data: Dict) -> Dict:
        if self.priors is None:
            return {}
        stem = self.stems[data["image_idx"]]
        h, w = data["image"].shape[:2]
        out = {}
        kinds = [("depth", self.priors.depth), ("normal", self.priors.normal)]
        if self.priors.confidence is not None:
            kinds.append(("confidence", self.priors.confidence))
        for kind, files in kinds:
            arr = load_prior(files[stem], kind)
            if arr.shape[:2] != (h, w) and stem not in self.priors.undistorted:
                arr = cv2.resize(arr, (w, h), interpolation=cv2.INTER_NEAREST).reshape(h, w, -1)
            out[f"prior_{kind}"] = torch.from_numpy(np.ascontiguousarray(arr))
        out["prior_depth"] = out["prior_depth"] * float(self._dataparser_outputs.dataparser_scale)
        return out
