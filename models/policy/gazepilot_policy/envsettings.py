"""The recipe's `[env]` table: what the training env changes from its defaults (every stage
that flies the env, so a model trains, is labelled and is evaluated in one env)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class EnvSettings:
    """`None` keeps the env's default (see `gazepilot_env.GazepilotVectorEnv`)."""

    # The exploration term, per voxel and per fixation-grid voxel mapped for the first time in
    # an episode (the env's default 0 is the paper's reward).
    new_voxel: float | None = None
    new_fixation_voxel: float | None = None
    # Frames the occupancy grid remembers obstacles over (default: the embedded sim config's).
    occupancy_memory_frames: int | None = None
    # The volumetric map (default: the embedded sim config's, on): the occupancy grid is cut
    # from what the camera has seen and the expert explores with it.
    map: bool | None = None
    # Every n-th depth cell of each row and column ray cast into the map (default: the sim
    # config's, every cell): a cheaper env, a slightly sparser map than flight's.
    map_ray_stride: int | None = None
    # How far the expert's exploring gaze may turn the body off its course, degrees (default:
    # the sim config's [policy.reactive] max_heading_offset_deg, 90). Its turns follow unknown
    # space the learner sees only through the explored layer.
    expert_heading_offset_deg: float | None = None
    # The predecessor's information term (0 by default, the paper's reward): per unit gain in
    # the map's known fraction (100 there), and per unseen share of the space within 1 m.
    information_gain: float | None = None
    unknown_near: float | None = None
    # Every action's velocity through the runtime's braking and contact guard, as `[policy]
    # safety_filter` shields a learned policy in flight (default: the sim config's, on).
    safety_filter: bool | None = None

    @classmethod
    def from_table(cls, table: dict[str, Any]) -> EnvSettings:
        known = sorted(f.name for f in fields(cls))
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise SystemExit(f"[env] {unknown}: unknown keys; expected some of {known}")
        return cls(**table)

    def kwargs(self) -> dict[str, Any]:
        """The settings given, as `GazepilotVectorEnv`'s keyword arguments."""
        return {k: v for k, v in asdict(self).items() if v is not None}
