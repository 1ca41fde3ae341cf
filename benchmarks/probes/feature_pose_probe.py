"""Can the object's pose be read off the views? Linear and Gaussian-kernel probes from the first
frame of recorded demonstrations to where the object lies and how it is turned.

    .venv/bin/python benchmarks/probes/feature_pose_probe.py --task needle_pickup [--demos DIR]
        [--episodes 200] [--folds 5] [--encoder NAME] [--smooth-filters SIGMA] [--within DEG]

At an episode's first frame the arm is at its fixed start pose, so only the views tell where the
object is. For every episode of the demonstrations (a `twin demo` folder; its first frames are
encoded here and rounded to float16 as the feature cache stores them) the scene of its seed is
rebuilt to read the object's position, heading (yaw) and grasp point (where the expert closes the
jaws: the needle's arc middle, 8 mm from its centre); kernel ridge regressions (a linear kernel,
and a Gaussian one, a nonlinear read-out; the width and the ridge strength chosen by an inner
cross-validation on each training fold) predict them from the frame's encoder features of each view
(all 16x16 patch tokens, and averaged 2x2 as the policy's tokens are; and each token read as its
patch's mean colour by one linear map shared by every token, as the policy's own per-token
projection could learn, a 16x16x3 picture, also averaged 2x2) and, for reference, from the view's
pixels (RGB, 224x224 and averaged to 56x56, 28x28 and 14x14). Printed per input and kernel:
the median held-out error of the centre and the grasp point (mm) and of the heading (degrees,
predicted as its cosine and sine; a guess of the mean heading errs by 90 degrees on a heading
uniform over a full turn; `fixed` for a task that does not turn its object), and the share of
headings read within `--within` degrees (`benchmarks/needle_heading_error.py`: how far the
needle's expert may misjudge it and still grasp), over `--folds` outer folds. `--smooth-filters`
blurs the random-init encoder's patch filters first (what a smoother stand-in would keep; the
encoder's identity then no longer describes it, as the header says).
What a probe reads is in the inputs; what both kernels miss may still be there for a model
that learns its own read-out from more examples.
"""

from __future__ import annotations

import argparse
import itertools
import platform
from pathlib import Path

import numpy as np
import torch
from torch.nn.functional import avg_pool2d

from lab.data.datasets import executed_actions, open_dataset
from lab.data.features import VIEW_KEYS
from lab.data.recording import recording_meta
from lab.paths import monitor_demos
from lab.tables import markdown_table
from scenarios import Scenario
from twin.arm import link_pose
from twin.constants import CAMERA_NAMES
from twin.encoder import Encoder, blur_patch_filters

RIDGES = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
"""Ridge strengths tried, relative to the mean diagonal of the training kernel."""
PIXEL_POOLS = (1, 4, 8, 16)
"""The pixels, for reference, as they are and averaged over 4x4, 8x8 and 16x16 cells (224, 56,
28 and 14 pixels square): the coarser, the smoother the picture of a thin needle."""
KERNELS: dict[str, tuple[float, ...]] = {"linear": (0.0,), "rbf": (0.5, 1.0, 2.0)}
"""Kernels and their widths tried (RBF: relative to the median distance between training inputs;
the linear kernel has none)."""


def object_poses(task: str, seeds: list[int]) -> np.ndarray:
    """`(N, 5)`: the object's x, y (m), heading (rad) and its grasp point's x, y (m; where the
    expert closes the jaws, `Task.grasp_point`) at the start of each seed's episode."""
    scenario = Scenario(f"{task}/nominal")
    poses = []
    try:
        for seed in seeds:
            scenario.reset(seed)
            pose = link_pose(scenario.task.world.client, scenario.task.object, -1)
            grasp, _ = scenario.task.grasp_point()
            yaw = np.arctan2(pose[1, 0], pose[0, 0])
            poses.append([pose[0, 3], pose[1, 3], yaw, grasp[0], grasp[1]])
    finally:
        scenario.close()
    return np.asarray(poses)


def kernel_pair(a: np.ndarray, b: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The training kernel `(n, n)` of `a (n, d)` and the cross kernel `(m, n)` of `b (m, d)`:
    linear for `width` 0, else Gaussian of that width relative to the median distance in `a`."""
    if width == 0.0:
        return a @ a.T, b @ a.T
    norms_a, norms_b = (a * a).sum(1), (b * b).sum(1)
    within = np.maximum(norms_a[:, None] + norms_a[None] - 2 * a @ a.T, 0.0)
    across = np.maximum(norms_b[:, None] + norms_a[None] - 2 * b @ a.T, 0.0)
    scale = 2.0 * width**2 * float(np.median(within[np.triu_indices(len(a), 1)]))
    return np.exp(-within / scale), np.exp(-across / scale)


def ridge_predict(
    train: np.ndarray, y: np.ndarray, test: np.ndarray, settings: list[tuple[float, float]]
) -> list[np.ndarray]:
    """Kernel ridge regression on standardised inputs, one prediction `(m, k)` per setting
    `(kernel width, ridge strength)`: `train (n, d)`, `y (n, k)`, `test (m, d)`."""
    mean, std = train.mean(0), train.std(0) + 1e-6
    a, b = (train - mean) / std, (test - mean) / std
    offset = y.mean(0)
    pairs = {width: kernel_pair(a, b, width) for width in {w for w, _ in settings}}
    predictions = []
    for width, ridge in settings:
        kernel, cross = pairs[width]
        size = float(np.trace(kernel)) / len(a)
        solved = np.linalg.solve(kernel + ridge * size * np.eye(len(a)), y - offset)
        predictions.append(cross @ solved + offset)
    return predictions


def folds_of(n: int, folds: int, rng: np.random.Generator) -> list[np.ndarray]:
    return np.array_split(rng.permutation(n), folds)


def cross_validated(
    x: np.ndarray, y: np.ndarray, folds: int, kernel: str, seed: int = 0
) -> np.ndarray:
    """Held-out predictions `(n, k)` of `y` from `x`, the kernel's width and the ridge chosen per
    outer fold by an inner cross-validation on its training part."""
    settings = [(width, ridge) for width in KERNELS[kernel] for ridge in RIDGES]
    rng = np.random.default_rng(seed)
    predicted = np.zeros_like(y)
    for test in folds_of(len(x), folds, rng):
        train = np.setdiff1d(np.arange(len(x)), test)
        errors = np.zeros(len(settings))
        for held in folds_of(len(train), folds - 1, rng):
            fit = np.setdiff1d(np.arange(len(train)), held)
            guesses = ridge_predict(x[train[fit]], y[train[fit]], x[train[held]], settings)
            errors += [float(((g - y[train[held]]) ** 2).sum()) for g in guesses]
        best = settings[int(np.argmin(errors))]
        predicted[test] = ridge_predict(x[train], y[train], x[test], [best])[0]
    return predicted


def position_error(x: np.ndarray, points: np.ndarray, folds: int, kernel: str) -> float:
    """Median held-out error (mm) of a probe on `x (n, d)` for the points `(n, 2)` (m)."""
    predicted = cross_validated(x, points * 1000.0, folds, kernel)
    return float(np.median(np.linalg.norm(predicted - points * 1000.0, axis=1)))


def heading_errors(x: np.ndarray, yaw: np.ndarray, folds: int, kernel: str) -> np.ndarray:
    """Held-out errors `(n,)` (degrees, 0-180) of a probe on `x (n, d)` for the headings `(n,)`."""
    unit = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    predicted = cross_validated(x, unit, folds, kernel)
    angle = np.arctan2(predicted[:, 1], predicted[:, 0]) - yaw
    return np.degrees(np.abs((angle + np.pi) % (2 * np.pi) - np.pi))


def colour_readout(
    tokens: np.ndarray, images: torch.Tensor, patch: int
) -> tuple[np.ndarray, float]:
    """Every token `(n, H, W, C)` read as its patch's mean colour by one ridge map (on standardised
    channels) shared by all tokens, fitted on the even episodes' tokens (no poses involved):
    `(n, H, W, 3)` and its R^2 on the odd episodes' patches."""
    colour = avg_pool2d(images, patch).permute(0, 2, 3, 1).numpy()
    fit = np.arange(len(tokens)) % 2 == 0
    x, y = tokens[fit].reshape(-1, tokens.shape[-1]), colour[fit].reshape(-1, 3)
    mean, std = x.mean(0), x.std(0) + 1e-6
    x = (x - mean) / std
    weights = np.linalg.solve(x.T @ x + np.eye(x.shape[1]), x.T @ (y - y.mean(0)))
    read = ((tokens - mean) / std) @ weights + y.mean(0)
    held, truth = read[~fit], colour[~fit]
    r2 = 1.0 - ((held - truth) ** 2).sum() / ((truth - truth.mean((0, 1, 2))) ** 2).sum()
    return read, float(r2)


@torch.no_grad()
def pooled(tokens: np.ndarray, size: int) -> np.ndarray:
    """`(n, H, W, C)` averaged over `size` x `size` cells, flattened to `(n, H*W*C/size^2)`."""
    n, h, w, c = tokens.shape
    cells = tokens.reshape(n, h // size, size, w // size, size, c).mean(axis=(2, 4))
    return cells.reshape(n, -1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--demos", type=Path)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--encoder", default="dinov2_vits14", help="visual encoder (registry name)")
    parser.add_argument("--encoder-weights", type=Path, help="pretrained DINOv2 weights file")
    parser.add_argument(
        "--smooth-filters",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="blur the encoder's patch filters by a Gaussian of SIGMA pixels (0: as built)",
    )
    parser.add_argument(
        "--within",
        type=float,
        default=105.0,
        metavar="DEG",
        help="also print the share of headings read within DEG degrees (default 105: the needle "
        "expert still grasps when misjudging its heading by that much)",
    )
    args = parser.parse_args()
    if not 0 < args.within <= 180:
        parser.error(f"--within must be in (0, 180] degrees, got {args.within}")
    if not args.smooth_filters >= 0:  # also refuses NaN
        parser.error(f"--smooth-filters must be >= 0 pixels, got {args.smooth_filters}")
    root = args.demos or monitor_demos(args.task)
    encoder = Encoder.quiet(args.encoder, args.encoder_weights)
    identity = encoder.identity
    if args.smooth_filters > 0:
        blur_patch_filters(encoder.vit, args.smooth_filters)
        identity += f", its patch filters blurred by {args.smooth_filters} px"
    dataset = open_dataset(root)
    _, episodes = executed_actions(dataset)
    starts = np.flatnonzero(np.r_[True, episodes[1:] != episodes[:-1]])[: args.episodes]
    seeds = [int(s) for s in recording_meta(root)["seeds"][: len(starts)]]
    poses = object_poses(args.task, seeds)
    turned = np.ptp(np.unwrap(poses[:, 2])) > 1e-6
    rows, fits = [], []
    for view in CAMERA_NAMES:
        images = torch.stack([dataset[int(i)][VIEW_KEYS[view]] for i in starts]).float()
        tokens = torch.cat([encoder(batch) for batch in images.split(16)]).numpy()
        tokens = tokens.astype(np.float16).astype(np.float32)  # as the cache stores them
        side = images.shape[-1]
        colours, r2 = colour_readout(tokens, images, side // tokens.shape[1])
        fits.append(f"{view} {r2:.4f}")
        inputs = {
            f"pixels ({side // k}x{side // k} RGB)": avg_pool2d(images, k).flatten(1).numpy()
            for k in PIXEL_POOLS
        } | {
            "features, every patch token": tokens.reshape(len(tokens), -1),
            "features, 2x2 tokens averaged (the policy's)": pooled(tokens, 2),
            "features read as patch colours (16x16x3)": colours.reshape(len(tokens), -1),
            "features read as patch colours, 2x2 averaged (8x8x3)": pooled(colours, 2),
        }
        for (name, x), kernel in itertools.product(inputs.items(), KERNELS):
            centre = position_error(x, poses[:, :2], args.folds, kernel)
            grasp = position_error(x, poses[:, 3:5], args.folds, kernel)
            heading, within = "fixed", "-"
            if turned:
                yaw = heading_errors(x, poses[:, 2], args.folds, kernel)
                heading, within = f"{np.median(yaw):.0f}", f"{np.mean(yaw <= args.within):.0%}"
            rows.append([view, name, kernel, f"{centre:.1f}", f"{grasp:.1f}", heading, within])
    spread = np.linalg.norm(poses[:, :2] - poses[:, :2].mean(0), axis=1) * 1000.0
    print(
        f"\n{args.task}: {len(starts)} demonstrations of {root}, first frames; encoder "
        f"{identity}; {platform.node()}; objects {np.median(spread):.1f} mm (median) "
        f"from their mean position; the colour read-out's held-out R^2: {', '.join(fits)}"
    )
    header = [
        "view",
        "input",
        "kernel",
        "object centre error (mm, median)",
        "grasp point error (mm, median)",
        "heading error (deg, median)",
        f"headings within {args.within:g} deg",
    ]
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
