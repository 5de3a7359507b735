"""Processor steps shared by the policies' pre-processors (LeRobot keeps unit conversions there)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from erra_hub.core.constants import DEPTH_KEY
from erra_hub.policies.checks import DEPTH_UNITS, MM_LOOKS_LIKE_M


@ProcessorStepRegistry.register(name="erra_depth_to_metres")
@dataclass
class DepthToMetresProcessorStep(ObservationProcessorStep):
    """Depth in the batch's ``unit`` -> float32 metres, the policies' input contract.

    ``unit="mm"`` (LeRobot's default reading of the datasets' uint16 millimetres) divides by 1000;
    ``unit="m"`` passes the depth through. A millimetre batch whose values look like metres (at most
    ``MM_LOOKS_LIKE_M``) is a unit mismatch and raises, naming both settings.
    """

    unit: str = "mm"
    key: str = DEPTH_KEY

    def __post_init__(self):
        if self.unit not in DEPTH_UNITS:
            raise ValueError(f"depth unit must be one of {DEPTH_UNITS}, got {self.unit!r}")

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        depth = observation.get(self.key)
        if self.unit == "m" or not torch.is_tensor(depth):
            return observation
        top = float(depth.max()) if depth.numel() else 0.0
        if 0 < top < MM_LOOKS_LIKE_M:
            raise ValueError(
                f"depth_unit='mm' but the batch depth is at most {top:.3g} (looks like metres): set "
                "--policy.depth_unit=m or read the dataset with --dataset.depth_output_unit=mm"
            )
        return {**observation, self.key: depth / 1000.0}

    def get_config(self) -> dict[str, Any]:
        return {"unit": self.unit, "key": self.key}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
