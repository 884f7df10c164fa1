"""The deep baselines of P1's comparison: a vanilla PointNet on the segmented cloud and a
two-stream CNN on masked RGB + masked depth, trained from scratch on the CPU (torch)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .config import CNNConfig, PointNetConfig

__all__ = ["train_predict_pointnet", "train_predict_cnn"]


def _torch_setup(seed: int, threads: int):
    import torch

    torch.manual_seed(int(seed))
    torch.set_num_threads(max(1, int(threads)))
    return torch


def _pointnet(width: int):
    import torch.nn as nn

    w = int(width)

    class PointNet(nn.Module):
        """Vanilla PointNet regressor (no T-nets): shared MLP 3-w-2w-4w, max-pool, MLP -> 1."""

        def __init__(self):
            super().__init__()
            self.feat = nn.Sequential(
                nn.Conv1d(3, w, 1), nn.BatchNorm1d(w), nn.ReLU(),
                nn.Conv1d(w, 2 * w, 1), nn.BatchNorm1d(2 * w), nn.ReLU(),
                nn.Conv1d(2 * w, 4 * w, 1), nn.BatchNorm1d(4 * w), nn.ReLU(),
            )
            self.head = nn.Sequential(nn.Linear(4 * w, 2 * w), nn.ReLU(), nn.Dropout(0.2), nn.Linear(2 * w, 1))

        def forward(self, x):  # x: (B, 3, P)
            return self.head(self.feat(x).max(dim=2).values).squeeze(1)

    return PointNet()


def _normalise_clouds(clouds: np.ndarray, scale_m: float) -> np.ndarray:
    """Centre each cloud on its centroid and divide by a fixed scale (keeps size)."""
    return (clouds - clouds.mean(axis=1, keepdims=True)) / float(scale_m)


def _augment_clouds(x, rng: np.random.Generator, *, translate: float, rotate: bool):
    """P1's augmentation on (B, P, 3) normalised clouds: random rotation about the depth
    axis and a random translation perpendicular to it (x, y)."""
    B = len(x)
    if rotate:
        R = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, (B, 1))).as_matrix()
        x = np.einsum("bij,bpj->bpi", R, x)
    if translate:
        t = np.zeros((B, 1, 3))
        t[:, 0, :2] = rng.uniform(-translate, translate, (B, 2))
        x = x + t
    return x


def _train_regressor(net, X_tr, y_tr, X_te, *, hp: PointNetConfig | CNNConfig, seed: int, augment, progress: bool, desc: str):
    """Shared loop: Adam, smooth-L1 on the standardised target; returns test predictions (g)."""
    from tqdm.auto import tqdm

    torch = _torch_setup(seed, hp.threads)
    rng = np.random.default_rng(seed)
    mu, sd = float(np.mean(y_tr)), float(np.std(y_tr) + 1e-9)
    yt = (np.asarray(y_tr, np.float32) - mu) / sd
    opt = torch.optim.Adam(net.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
    epochs, bs = hp.epochs, hp.batch_size
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1))
    loss_fn = torch.nn.SmoothL1Loss()
    n = len(X_tr)
    for _ in tqdm(range(epochs), disable=not progress, desc=desc, leave=False):
        net.train()
        perm = rng.permutation(n)
        for i in range(0, n - 1, bs):
            b = perm[i : i + bs]
            if len(b) < 2:
                continue
            xb = X_tr[b]
            if augment is not None:
                xb = augment(xb, rng)
            xb = torch.as_tensor(np.ascontiguousarray(xb), dtype=torch.float32)
            loss = loss_fn(net(xb), torch.as_tensor(yt[b]))
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(X_te), 256):
            out.append(net(torch.as_tensor(np.ascontiguousarray(X_te[i : i + 256]), dtype=torch.float32)).numpy())
    return np.concatenate(out) * sd + mu if out else np.zeros(0)


def train_predict_pointnet(clouds_tr, y_tr, clouds_te, *, hp: PointNetConfig, seed: int, progress: bool = False) -> np.ndarray:
    """PointNet on segmented clouds (N, P, 3) m with P1's augmentation; test predictions (g).

    Normalised coordinates: centred on the centroid, divided by ``hp.scale_m``
    (a fixed scale, so the network can still see the berry's size).
    """
    scale = hp.scale_m
    Xtr = _normalise_clouds(np.asarray(clouds_tr, np.float64), scale)
    Xte = _normalise_clouds(np.asarray(clouds_te, np.float64), scale).transpose(0, 2, 1)
    tr_ = hp.translate
    rot = hp.rotate

    def aug(xb, rng):
        return _augment_clouds(xb, rng, translate=tr_, rotate=rot).transpose(0, 2, 1)

    _torch_setup(seed, hp.threads)
    net = _pointnet(hp.width)
    return _train_regressor(net, Xtr, y_tr, Xte, hp=hp, seed=seed, augment=aug, progress=progress, desc="pointnet")


def _two_stream(width: int, size: int):
    import torch
    import torch.nn as nn

    w = int(width)

    def stream(cin):
        return nn.Sequential(
            nn.Conv2d(cin, w, 3, padding=1), nn.BatchNorm2d(w), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(w, 2 * w, 3, padding=1), nn.BatchNorm2d(2 * w), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(2 * w, 4 * w, 3, padding=1), nn.BatchNorm2d(4 * w), nn.ReLU(), nn.MaxPool2d(2),
        )

    flat = 4 * w * (size // 8) ** 2

    class TwoStream(nn.Module):
        """Masked-RGB stream + masked-depth stream (plain conv nets), concatenated, MLP -> 1."""

        def __init__(self):
            super().__init__()
            self.rgb, self.depth = stream(3), stream(1)
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(2 * flat, 64), nn.ReLU(), nn.Dropout(0.2), nn.Linear(64, 1))

        def forward(self, x):  # x: (B, 4, s, s)
            return self.head(torch.cat([self.rgb(x[:, :3]), self.depth(x[:, 3:])], dim=1)).squeeze(1)

    return TwoStream()


def train_predict_cnn(crops_tr, y_tr, crops_te, *, hp: CNNConfig, seed: int, progress: bool = False) -> np.ndarray:
    """Two-stream CNN on (N, 4, s, s) masked RGB + masked depth crops; test predictions (g).

    Augmentation: random horizontal/vertical flips (the crop is a fixed pixel window,
    so the apparent size is kept)."""

    def aug(xb, rng):
        xb = xb.copy()
        f = rng.random(len(xb)) < 0.5
        xb[f] = xb[f][..., ::-1]
        f = rng.random(len(xb)) < 0.5
        xb[f] = xb[f][..., ::-1, :]
        return xb

    _torch_setup(seed, hp.threads)
    net = _two_stream(hp.width, int(np.asarray(crops_tr).shape[-1]))
    return _train_regressor(net, np.asarray(crops_tr, np.float32), y_tr, np.asarray(crops_te, np.float32), hp=hp, seed=seed, augment=aug, progress=progress, desc="cnn")
