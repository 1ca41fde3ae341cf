"""Default folders and the keys that name what is in them, all relative to the working directory.

    data/demos/<task>_<failure>/                 recorded demonstrations (LeRobotDataset v3)
    data/demos/<task>_nominal_dart<mm>mm/        a policy's demonstrations with action noise
    <dataset>/features/<encoder identity>/       the dataset's feature cache
    artifacts/policy/<task>/<encoder identity>/  the DINOv2-ACT policy
    artifacts/monitor/<task>/<encoder identity>/ the FoMo-FD monitor, thresholds_<driver>.json
    runs/<date>/<time>_<scenario>_<intervention>/  one `twin run`
    runs/eval/<task>/<date>/<time>/              one `twin eval policy`
    runs/study/<task>/<encoder identity>/<rollout key>/           an offline study's rollouts
    runs/study_online/<task>/<encoder identity>/<rollout key>/<alarm>/
                                                 an online study (`lab.studies.online.alarm_name`)

A rollout key names who drove and the weights (`rollout_key`), so that rollouts of retrained
weights are never mistaken for the old ones.
"""

from __future__ import annotations

import datetime
import hashlib
import re
from pathlib import Path

from lab.defaults import policy_action_noise

DATA = Path("data")
ARTIFACTS = Path("artifacts")
RUNS = Path("runs")


def slug(text: str) -> str:
    """`text` (an encoder identity, a scenario) made safe as a folder name."""
    return re.sub(r"[^A-Za-z0-9_.@-]+", "_", text)


def demos_dir(scenario: str) -> Path:
    """Recorded episodes of a scenario (`task/failure`): `data/demos/<task>_<failure>`."""
    return DATA / "demos" / scenario.replace("/", "_")


def monitor_demos(task: str) -> Path:
    """The task's clean nominal demonstrations (the monitor's, and the policy's without noise)."""
    return demos_dir(f"{task}/nominal")


def policy_demos(task: str) -> Path:
    """The policy's demonstrations: `monitor_demos`, or for a task with executed-action noise
    (`lab.defaults.POLICY_ACTION_NOISE`) a folder of its own named after the noise."""
    noise = policy_action_noise(task)
    if noise == 0.0:
        return monitor_demos(task)
    return monitor_demos(task).with_name(f"{task}_nominal_dart{noise * 1000:g}mm")


def feature_cache_dir(dataset_root: Path, identity: str) -> Path:
    return Path(dataset_root) / "features" / slug(identity)


def policy_dir(task: str, identity: str) -> Path:
    return ARTIFACTS / "policy" / task / slug(identity)


def monitor_dir(task: str, identity: str) -> Path:
    return ARTIFACTS / "monitor" / task / slug(identity)


def thresholds_path(monitor: Path, label: str) -> Path:
    """Thresholds are calibrated per driver (`lab.driving.Driving.label`: `act`, `expert`, or a
    lerobot policy's key): their rollouts differ."""
    return monitor / f"thresholds_{label}.json"


def run_dir(scenario: str, intervention: str, root: Path = RUNS) -> Path:
    now = datetime.datetime.now()
    return root / f"{now:%Y-%m-%d}" / f"{now:%H%M%S}_{scenario.replace('/', '_')}_{intervention}"


def eval_dir(task: str) -> Path:
    return RUNS / "eval" / task / datetime.datetime.now().strftime("%Y-%m-%d/%H%M%S")


def study_dir(task: str, identity: str, key: str) -> Path:
    return RUNS / "study" / task / slug(identity) / key


def online_study_dir(task: str, identity: str, key: str, alarm: str) -> Path:
    """`alarm` names the alarm rule (`lab.studies.online.alarm_name`: scorer, view, threshold
    kind, statistic, latency): episodes under another rule are other episodes."""
    return RUNS / "study_online" / task / slug(identity) / key / alarm


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def policy_digest(*policies: Path) -> str:
    """The digest of DINOv2-ACT policy folders' weights (of their members' digests for several
    trainings acting as one)."""
    from policy.dino_act import ensemble_members

    members = [m for policy in policies for m in ensemble_members(policy)]
    digests = [file_digest(m / "model.safetensors") for m in members]
    if len(digests) == 1:
        return digests[0]
    return hashlib.sha256(" ".join(digests).encode()).hexdigest()[:12]


def rollout_key(driver: str, monitor: Path) -> str:
    """The folder name for rollouts of one driver under one monitor: the driver's key
    (`lab.driving.Driving.key`: `expert`, `act@<weights digest>`, `lerobot-<type>@<digest>`),
    then `monitor@<weights digest>`."""
    from monitor.artifacts import WEIGHTS

    return f"{driver}_monitor@{file_digest(monitor / WEIGHTS)}"


def on_device(key: str, device: object) -> str:
    """The folder name of rollouts of `key` computed on `device`: `key` on the CPU,
    `<key>_on-cuda0` on `cuda:0` (their scores differ in rounding; thresholds hold on both)."""
    name = str(device)
    return key if name == "cpu" else f"{key}_on-{name.replace(':', '')}"


def require_built(path: Path, what: str, command: str) -> None:
    """Refuse, in one line naming the command that builds it, an artifact folder that does not
    exist (a folder that exists but is not one is refused by its loader, as corrupt)."""
    if not path.exists():
        raise FileNotFoundError(f"no {what} at {path}: build it with `{command}`")
