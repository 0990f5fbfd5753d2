"""STC-GAN networks (paper, Architecture): LSTM generator, ST-GCN discriminator, and the C-GAN's
label embedding.

Both networks take a per-frame condition sequence (B, T, 20).  For STC-GAN it is the reference
clip's pose codes (the sparse-autoencoder embedding); for the C-GAN baseline it is a learned
embedding of the action label broadcast over the frames (`Conditioner`), so the two models share
every other layer and differ only in what they are conditioned on (Mirza & Osindero's C-GAN gives
the label to both G and D).

Choices where the paper is silent, each for a stated reason:
* Generator output: a residual on the identity quaternion, normalised per joint, so an untrained G
  starts near the rest pose instead of at random rotations (faster, steadier start).  q and -q are
  the same rotation; every loss compares positions (via FK) or uses |<q, q'>|, never raw signs.
* Discriminator normalisation: GroupNorm instead of ST-GCN's BatchNorm.  A GAN discriminator sees
  real-only, fake-only and mixed batches; BatchNorm makes each sample's score depend on the rest of
  its batch and couples DDP ranks, GroupNorm is per sample.  No `data_bn`: hips-relative positions
  in metres are already O(1).
* Graph partition: ST-GCN's "spatial" strategy (self / centripetal / centrifugal, K = 3) with the
  Hips as the centre and the tree hop distance (the paper's definition; on a tree it is exact).
  Inter-frame edges (same joint, neighbouring frames) are the temporal convolution.
* Temporal kernel 5 (ST-GCN uses 9 at 30 fps; at 5 fps, 5 frames already span a second).
* Conditioning of D: the condition sequence averaged over the clip's valid frames and concatenated
  with the globally pooled ST-GCN features before the two dense layers, so D judges "is this real
  motion, and does it belong with this reference / label" for any clip length (`cond_mode
  "concat"`, STC-GAN).  The C-GAN's D uses the projection form instead (`"projection"`, Miyato &
  Koyama 2018: logit = psi(h) + <P c, h>, h the first dense layer's output), the standard way
  to give a discriminator a class label; with the label concatenated its generator ignored the
  label (model/train.py, C-GAN baseline).  `"frames"` also gives D each frame's condition as
  input channels beside every joint of that frame, so D can judge each pose against its code.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from animgan.core import skeleton as sk
from animgan.model.config import D_COND_MODES, NOISE_MODES
from animgan.model.fk import forward_kinematics, quat_multiply, rotation_6d

CODE_DIM = 20
NOISE_DIM = 30
V = sk.N_JOINTS


SMOOTH_RHO = 0.9  # "smooth" noise: AR(1) correlation between neighbouring frames (~2 s at 5 fps)


def sample_noise(n: int, frames: int, gen: torch.Generator, mode: str = "smooth", dim: int = NOISE_DIM) -> torch.Tensor:
    """Gaussian noise (n, frames, dim) for the generator, unit variance on every frame:
    "smooth" (the default) a slowly varying AR(1) path, neighbouring frames correlated SMOOTH_RHO;
    "clip" one draw repeated on every frame; "frame" a fresh draw per frame.  Per-frame draws can
    only add frame-to-frame variation, which D and L_ST both see as jitter, so G learns to ignore
    them; one draw gives an LSTM fed a constant input nothing to move with (measured:
    docs/research-log.md#noise)."""
    if mode == "clip":
        return torch.randn(n, 1, dim, generator=gen).expand(-1, frames, -1).contiguous()
    if mode == "frame":
        return torch.randn(n, frames, dim, generator=gen)
    if mode == "smooth":  # a loop over frames (<= 300 small tensor ops), once per batch
        e = torch.randn(n, frames, dim, generator=gen)
        out = [e[:, 0]]
        k = (1.0 - SMOOTH_RHO**2) ** 0.5
        for t in range(1, frames):
            out.append(SMOOTH_RHO * out[-1] + k * e[:, t])
        return torch.stack(out, dim=1)
    raise ValueError(f"noise mode must be one of {', '.join(NOISE_MODES)}, not {mode!r}")


# ----------------------------------------------------------------------------------- conditioning
class Conditioner(nn.Module):
    """The per-frame condition (B, T, 20): the pose codes as given (STC-GAN), or an
    nn.Embedding of the label broadcast over the T frames (C-GAN)."""

    def __init__(self, model: str, n_labels: int = 0, dim: int = CODE_DIM):
        super().__init__()
        if model not in ("stc", "cgan"):
            raise ValueError(f"model must be 'stc' or 'cgan', not {model!r}")
        self.model = model
        self.embedding = nn.Embedding(max(n_labels, 1), dim) if model == "cgan" else None

    def forward(self, codes: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if self.embedding is None:
            return codes
        e = self.embedding(labels)  # (B, dim)
        return e[:, None, :].expand(-1, codes.shape[1], -1)


# -------------------------------------------------------------------------------------- generator
class Generator(nn.Module):
    """Per frame: [condition (20) | noise (30)] -> FC + LeakyReLU -> LSTM -> BiLSTM ->
    dropout + FC -> 21 x 4 quaternions normalised per joint (paper, Architecture: Generator).
    With `skip` (the default) the output FC also sees [condition | noise] directly, beside the
    BiLSTM's features: a short path from the pose code to the pose, without which G spent its
    first ~250 steps ignoring the condition (measured: model/train.py docstring).

    With `reference` (STC-GAN's default from commit 25c330a on), G also reads the reference's
    own rotations (6D per joint, Zhou et al. 2019) and its output is a turn of them: rotation =
    reference * delta, delta starting at the identity.  The 20-number pose code alone loses the
    hands (5 cm from the pose on average, 11 cm at the hands: benchmarks/embedding_floor.py), and
    G cannot put back what its input lacks; this way what G adds is variation, steered by D,
    the diversity term and the foot term (model/steps.py).  With `root_m` > 0 it also moves the
    reference's root track, by at most root_m metres per axis (tanh), and forward returns
    (rotations, root offset (B, T, 3)): with the feet held where the reference's stand, a lower
    or shifted pelvis is what lets the legs vary.  Recurrent, so it takes any number of frames."""

    def __init__(
        self,
        model: str = "stc",
        n_labels: int = 0,
        hidden: int = 64,
        dropout: float = 0.5,
        noise_dim: int = NOISE_DIM,
        cond_dim: int = CODE_DIM,
        skip: bool = True,
        reference: bool = False,
        root_m: float = 0.0,
    ):
        super().__init__()
        if (reference or root_m > 0) and model != "stc":
            raise ValueError("only STC-GAN has a reference clip to read")
        self.noise_dim = noise_dim
        self.skip = skip
        self.reference = reference
        in_dim = cond_dim + noise_dim + (V * 6 if reference else 0)
        self.cond = Conditioner(model, n_labels, cond_dim)
        self.fc_in = nn.Sequential(nn.Linear(in_dim, hidden), nn.LeakyReLU(0.2))
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.bilstm = nn.LSTM(hidden, hidden, batch_first=True, bidirectional=True)
        self.drop = nn.Dropout(dropout)
        self.fc_out = nn.Linear(2 * hidden + (in_dim if skip else 0), V * 4)
        nn.init.zeros_(self.fc_out.bias)
        self.fc_out.weight.data.mul_(0.1)  # start near the identity pose (see module docstring)
        self.register_buffer("identity", torch.tensor([1.0, 0.0, 0.0, 0.0]), persistent=False)
        self.root_m = float(root_m)
        self.fc_root = nn.Linear(self.fc_out.in_features, 3) if root_m > 0 else None
        if self.fc_root is not None:  # starts at the reference's own root track
            nn.init.zeros_(self.fc_root.weight)
            nn.init.zeros_(self.fc_root.bias)

    def forward(
        self, codes: torch.Tensor, labels: torch.Tensor, z: torch.Tensor, reference: torch.Tensor | None = None
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """codes (B, T, 20), labels (B,), z (B, T, noise), reference rotations (B, T, 21, 4)
        (read only with `reference`) -> rotations (B, T, 21, 4), or (rotations, root offset
        (B, T, 3) in metres) with `root_m`."""
        parts = [self.cond(codes, labels), z]
        if self.reference:
            if reference is None:
                raise ValueError("this generator turns its reference's rotations: pass reference=")
            parts.append(rotation_6d(reference).flatten(-2))
        x = torch.cat(parts, dim=-1)
        h, _ = self.lstm(self.fc_in(x))
        h, _ = self.bilstm(h)
        h = self.drop(h)
        if self.skip:
            h = torch.cat([h, x], dim=-1)
        q = self.fc_out(h).view(h.shape[0], h.shape[1], V, 4) + self.identity
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        if self.reference:
            assert reference is not None
            q = quat_multiply(reference / reference.norm(dim=-1, keepdim=True).clamp_min(1e-6), q)
        if self.fc_root is None:
            return q
        return q, self.root_m * torch.tanh(self.fc_root(h))


def split_output(out: torch.Tensor | tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A generator's output as (rotations, root offset or None)."""
    return out if isinstance(out, tuple) else (out, None)


# ---------------------------------------------------------------------------------- discriminator
def hop_distance(parents: tuple[int, ...] = sk.PARENTS) -> np.ndarray:
    """Tree hop distance between every pair of joints (V, V)."""
    n = len(parents)
    adj = np.eye(n, dtype=bool)
    for j, p in enumerate(parents):
        if p >= 0:
            adj[j, p] = adj[p, j] = True
    dist = np.full((n, n), np.inf)
    reach = np.eye(n, dtype=bool)
    for d in range(n):
        dist[reach & np.isinf(dist)] = d
        reach = (reach.astype(int) @ adj.astype(int)) > 0
    return dist


def spatial_adjacency(parents: tuple[int, ...] = sk.PARENTS, center: int = 0) -> np.ndarray:
    """ST-GCN's spatial partition (K = 3): A[k, j, i], j = input joint, i = output joint.
    Normalised like `normalize_digraph` (each column of the full neighbourhood sums to 1), then
    split into self links, neighbours nearer the centre, neighbours farther from it."""
    hd = hop_distance(parents)
    adj = (hd <= 1).astype(np.float64)
    a_norm = adj / adj.sum(axis=0, keepdims=True)
    to_c = hd[:, center]
    near = (to_c[:, None] < to_c[None, :]) & (hd == 1)  # input j nearer the centre than output i
    far = (to_c[:, None] > to_c[None, :]) & (hd == 1)
    return np.stack([a_norm * np.eye(len(parents)), a_norm * near, a_norm * far]).astype(np.float32)


class STGCNBlock(nn.Module):
    """out = act(TCN(GCN(x)) + res(x)), TCN = norm -> act -> Conv(kt x 1, stride) -> norm -> dropout
    (yysijie/st-gcn `st_gcn` block, with GroupNorm and LeakyReLU; learnable edge importance)."""

    A: torch.Tensor  # the adjacency buffer (register_buffer below)

    def __init__(self, cin: int, cout: int, A: torch.Tensor, kt: int = 5, stride: int = 1, dropout: float = 0.5):
        super().__init__()
        self.K = A.shape[0]
        self.cout = cout
        self.register_buffer("A", A.clone())
        self.importance = nn.Parameter(torch.ones_like(A))
        self.gcn = nn.Conv2d(cin, cout * self.K, kernel_size=1)
        groups = 8 if cout % 8 == 0 else 1
        self.tcn = nn.Sequential(
            nn.GroupNorm(groups, cout),
            nn.LeakyReLU(0.2),
            nn.Conv2d(cout, cout, (kt, 1), (stride, 1), (kt // 2, 0)),
            nn.GroupNorm(groups, cout),
            nn.Dropout(dropout),
        )
        self.res: nn.Module
        if cin == cout and stride == 1:
            self.res = nn.Identity()
        else:
            self.res = nn.Sequential(nn.Conv2d(cin, cout, 1, (stride, 1)), nn.GroupNorm(groups, cout))
        self.act = nn.LeakyReLU(0.2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x (N, C, T, V)
        res = self.res(x)
        y = self.gcn(x)
        n, _, t, v = y.shape
        y = torch.einsum("nkctv,kvw->nctw", y.view(n, self.K, self.cout, t, v), self.A * self.importance)
        return self.act(self.tcn(y) + res)


class Discriminator(nn.Module):
    """ST-GCN over hips-relative joint positions (from the rotations by FK with the standard limb
    lengths): 9 blocks with residuals and dropout, temporal pooling (stride 2) after every 3 blocks,
    global average pooling over frames and joints, then two dense layers on [features | pooled
    condition] -> one real/fake logit (paper, Architecture: Discriminator)."""

    def __init__(
        self,
        model: str = "stc",
        n_labels: int = 0,
        channels: int = 16,
        dropout: float = 0.5,
        kt: int = 5,
        cond_dim: int = CODE_DIM,
        cond_mode: str = "concat",
        aux_classes: int = 0,
    ):
        super().__init__()
        if cond_mode not in D_COND_MODES:
            raise ValueError(f"cond_mode must be one of {', '.join(D_COND_MODES)}, not {cond_mode!r}")
        self.cond_mode = cond_mode
        self.cond = Conditioner(model, n_labels, cond_dim)
        A = torch.from_numpy(spatial_adjacency())
        c1, c2 = channels, 2 * channels
        cin = 3 + (cond_dim if cond_mode == "frames" else 0)
        plan = [
            (cin, c1, 1),
            (c1, c1, 1),
            (c1, c1, 1),
            (c1, c2, 2),
            (c2, c2, 1),
            (c2, c2, 1),
            (c2, c2, 2),
            (c2, c2, 1),
            (c2, c2, 1),
        ]
        self.blocks = nn.ModuleList(STGCNBlock(i, o, A, kt, s, dropout) for i, o, s in plan)
        if cond_mode in ("concat", "frames"):
            self.head = nn.Sequential(
                nn.Linear(c2 + cond_dim, c2), nn.LeakyReLU(0.2), nn.Dropout(dropout), nn.Linear(c2, 1)
            )
        else:  # projection (Miyato & Koyama 2018): logit = psi(h) + <P c, h>
            self.hidden = nn.Sequential(nn.Linear(c2, c2), nn.LeakyReLU(0.2), nn.Dropout(dropout))
            self.psi = nn.Linear(c2, 1)
            self.project = nn.Linear(cond_dim, c2, bias=False)
        # AC-GAN (Odena et al. 2017): label logits from the motion features alone, never from the
        # condition, so naming the label means reading it off the motion
        self.classify = nn.Linear(c2, aux_classes) if aux_classes > 0 else None

    def forward(
        self,
        rotations: torch.Tensor,
        codes: torch.Tensor,
        labels: torch.Tensor,
        mask: torch.Tensor | None = None,
        classes: bool = False,
    ):
        """rotations (B, T, 21, 4), codes (B, T, 20), labels (B,), mask (B, T) of valid frames ->
        logits (B,); with `classes` (a D built with aux_classes), (logits, label logits (B, n))."""
        pos = forward_kinematics(rotations)  # (B, T, 21, 3), hips at 0
        c = self.cond(codes, labels)
        x = pos.permute(0, 3, 1, 2)  # (B, 3, T, V)
        if self.cond_mode == "frames":  # each frame's condition beside every joint of that frame
            x = torch.cat([x, c.permute(0, 2, 1)[..., None].expand(-1, -1, -1, x.shape[-1])], dim=1)
        for b in self.blocks:
            x = b(x)
        feat = x.mean(dim=(2, 3))
        if mask is None:
            pooled = c.mean(dim=1)
        else:
            m = mask.to(c.dtype).unsqueeze(-1)
            pooled = (c * m).sum(1) / m.sum(1).clamp_min(1.0)
        if self.cond_mode in ("concat", "frames"):
            logit = self.head(torch.cat([feat, pooled], dim=-1)).squeeze(-1)
        else:
            h = self.hidden(feat)
            logit = self.psi(h).squeeze(-1) + (self.project(pooled) * h).sum(-1)
        if not classes:
            return logit
        if self.classify is None:
            raise ValueError("this discriminator was built without a label head (aux_classes=0)")
        return logit, self.classify(feat)
