"""Processors of the ``erra`` bundle: LeRobot's default scaffold (identity normalisation)."""

from __future__ import annotations

from lerobot.processor import make_default_pre_post_processors

from erra_hub.policies.erra.configuration_erra import ErraConfig


def make_erra_pre_post_processors(config: ErraConfig, dataset_stats=None):
    return make_default_pre_post_processors(config, dataset_stats)
