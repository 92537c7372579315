"""PPO under torchrun: two CPU processes on gloo train one set of networks."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

WORKER = Path(__file__).with_name("distributed_worker.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_processes_on_gloo_train_the_same_networks_on_their_own_envs(tmp_path: Path) -> None:
    recipe = str(WORKER.parent.parent)
    path = os.pathsep.join(filter(None, [recipe, os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
        "--master-port",
        str(_free_port()),
        str(WORKER),
        str(tmp_path),
    ]
    done = subprocess.run(
        command, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    # Rank 1 started from other weights; after the broadcast and the averaged updates both
    # hold the same networks, and the updates moved them.
    assert ranks[0]["params"] == ranks[1]["params"]
    assert ranks[0]["moved"] > 0 and ranks[1]["moved"] > 0
    # Each flew its own seeds; the steps count both processes' environments (3 updates of 2
    # envs x 4 steps on each).
    assert ranks[0]["first_state"] != ranks[1]["first_state"]
    assert ranks[0]["steps"] == ranks[1]["steps"] == [16, 32, 48]
