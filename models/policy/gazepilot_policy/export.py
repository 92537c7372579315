"""The actor as ONNX for the runtime: batch 1, the GRU's hidden state an explicit input and output.

    inputs:  heatmap (1, 54, 96), depth (1, 54, 96), occupancy (1, 2, 64, 64), state (1, 10),
             hidden (1, 64)
    outputs: action (1, 6) in [-1, 1] (the mean; no sampling in flight), hidden_out (1, 64)

Next to ``policy.onnx``: ``manifest.json`` (the layout, action scaling, the gimbal's range the
env flew, recipe version and the file's sha256, which ``build.rs`` checks) and ``parity.json`` (a short sequence of real
observations with the actions PyTorch computed, which onnxruntime and tract must reproduce).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnx
import torch

from .network import ACTION_DIM, GRID, IMAGE, STATE_DIM, ActiveCameraNet

# 2: the gimbal's range the env flew is recorded (`camera_limits`), and the runtime refuses a
# model trained for another (recipe 1's models flew +-20 deg pitch, +-30 deg yaw).
RECIPE_VERSION = "policy-recipe 2"
INPUTS = ["heatmap", "depth", "occupancy", "state", "hidden"]
OUTPUTS = ["action", "hidden_out"]
# The training env's action scaling (src/policy/features.rs with the default ActionLimits).
ACTION_SCALING = {
    "velocity_m_s": 2.0,
    "yaw_rate_deg_s": 60.0,
    "camera_pitch_deg": 60.0,
    "camera_yaw_deg": 45.0,
}


class _Step(torch.nn.Module):
    def __init__(self, net: ActiveCameraNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, heatmap, depth, occupancy, state, hidden):
        return self.net(heatmap, depth, occupancy, state, hidden)


def layout(net: ActiveCameraNet) -> dict:
    return {
        "heatmap": [1, *IMAGE],
        "depth": [1, *IMAGE],
        "occupancy": [1, *GRID],
        "state": [1, STATE_DIM],
        "hidden": [1, net.config.gru],
        "action": [1, ACTION_DIM],
        "state_values": [
            "goal_forward_m",
            "goal_right_m",
            "goal_down_m",
            "velocity_forward_m_s",
            "velocity_right_m_s",
            "velocity_down_m_s",
            "roll_rad",
            "pitch_rad",
            "camera_pitch_rad",
            "camera_yaw_rad",
        ],
        "action_values": [
            "velocity_forward",
            "velocity_right",
            "velocity_down",
            "yaw_rate",
            "camera_pitch",
            "camera_yaw",
        ],
    }


def export(
    net: ActiveCameraNet,
    out_dir: Path,
    parity_observations: list[dict[str, np.ndarray]],
    trained: dict,
    camera_limits_deg: tuple[float, float],
) -> Path:
    """Writes policy.onnx, manifest.json and parity.json into `out_dir`; `trained` says how the
    weights were made (stages, steps, wall time), for the manifest; `camera_limits_deg` is the
    (pitch, yaw) range of the gimbal the env flew (`GazepilotVectorEnv.camera_limits_deg`)."""
    pitch, yaw = camera_limits_deg
    camera_limits = {"camera_pitch_limit_deg": pitch, "camera_yaw_limit_deg": yaw}
    out_dir.mkdir(parents=True, exist_ok=True)
    # Trained channel-last (network.channels_last); the same graph, exported from plain layout.
    net = net.to(memory_format=torch.contiguous_format).eval()
    path = out_dir / "policy.onnx"
    hidden = torch.zeros(1, net.config.gru)
    example = (
        torch.zeros(1, *IMAGE),
        torch.zeros(1, *IMAGE),
        torch.zeros(1, *GRID),
        torch.zeros(1, STATE_DIM),
        hidden,
    )
    torch.onnx.export(
        _Step(net),
        example,
        str(path),
        input_names=INPUTS,
        output_names=OUTPUTS,
        opset_version=17,
        dynamo=False,
    )
    model = onnx.load(str(path))
    meta = {"recipe": RECIPE_VERSION, "layout": json.dumps(layout(net))}
    meta["action_scaling"] = json.dumps(ACTION_SCALING)
    meta["camera_limits"] = json.dumps(camera_limits)
    for key, value in meta.items():
        model.metadata_props.append(
            onnx.StringStringEntryProto(key=f"gazepilot.{key}", value=value)
        )
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()

    # Parity: the actions and hidden states PyTorch computes along a real sequence.
    steps = []
    with torch.no_grad():
        for raw in parity_observations:
            # Rounded first (a smaller file), then computed on exactly what the file holds.
            obs = {k: np.round(np.asarray(v, np.float32), 3) for k, v in raw.items()}
            inputs = {k: torch.from_numpy(obs[k][None]) for k in obs}
            action, new_hidden = net(
                inputs["heatmap"], inputs["depth"], inputs["occupancy"], inputs["state"], hidden
            )
            steps.append(
                {
                    **{k: v.ravel().tolist() for k, v in obs.items()},
                    "hidden": hidden.numpy().ravel().tolist(),
                    "action": action.numpy().ravel().tolist(),
                    "hidden_out": new_hidden.numpy().ravel().tolist(),
                }
            )
            hidden = new_hidden
    (out_dir / "parity.json").write_text(json.dumps({"steps": steps}))
    manifest = {
        "recipe": RECIPE_VERSION,
        "files": {"policy.onnx": {"sha256": digest, "bytes": path.stat().st_size}},
        "inputs": INPUTS,
        "outputs": OUTPUTS,
        "layout": layout(net),
        "action_scaling": ACTION_SCALING,
        "camera_limits": camera_limits,
        "network": net.config.table(),
        "parameters": sum(p.numel() for p in net.parameters()),
        "trained": trained,
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return path
