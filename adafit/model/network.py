"""The AdaFit network: per-neighbour weights and offsets (and, optionally, the jet's ridge penalties)
from a multi-scale patch.

The module only predicts; frames, the jet fit and normals are the pure functions of
:mod:`adafit.geometry`, composed in :mod:`adafit.model.fit`.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import torch
from torch import nn

from adafit.constants import RIDGE_INIT, RIDGE_LOG_RANGE
from adafit.model.config import ModelConfig


class SharedMLP(nn.Module):
    """Linear + BatchNorm + ReLU layers applied to the last dimension of (..., C) features.

    With ``context_dim`` the first layer also takes a per-patch vector, exactly as if it were
    concatenated to every point's features, but without materialising the concatenation. The context
    broadcasts against the features' leading dimensions: (B, context_dim) for point-major (N, B, C)
    features, as :class:`AdaFitNet` keeps them.
    """

    def __init__(self, dims: tuple, *, last_activation: bool = True, context_dim: int = 0):
        super().__init__()
        self.context = nn.Linear(context_dim, dims[1], bias=False) if context_dim else None
        layers = []
        for i, (a, b) in enumerate(itertools.pairwise(dims)):
            last = i == len(dims) - 2
            layers.append(nn.Linear(a, b))
            if not last or last_activation:
                layers += [nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
        self.layers = nn.ModuleList(layers)
        #: (Linear, ReLU follows) pairs run as fused kernels, set by AdaFitNet.use_fused_kernels_; None: plain layers
        self._fused: list[tuple[nn.Linear, bool]] | None = None

    @torch.no_grad()
    def fuse_batchnorm_(self) -> SharedMLP:
        """Fold every (eval-mode) BatchNorm into the Linear before it, in place; same outputs, faster."""
        layers = list(self.layers)
        for i, layer in enumerate(layers):
            if isinstance(layer, nn.BatchNorm1d):
                lin = layers[i - 1]
                scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)
                lin.weight.mul_(scale[:, None])
                lin.bias.copy_((lin.bias - layer.running_mean) * scale + layer.bias)
                if i == 1 and self.context is not None:
                    self.context.weight.mul_(scale[:, None])
                layers[i] = nn.Identity()
        self.layers = nn.ModuleList(layers)
        return self

    def fused_plan(self) -> list[tuple[nn.Linear, bool]] | None:
        """(Linear, followed by ReLU) pairs once every BatchNorm is folded (:meth:`fuse_batchnorm_`), else None."""
        plan, layers = [], [m for m in self.layers if not isinstance(m, nn.Identity)]
        for m in layers:
            if isinstance(m, nn.Linear):
                plan.append((m, False))
            elif isinstance(m, nn.ReLU) and plan and not plan[-1][1]:
                plan[-1] = (plan[-1][0], True)
            else:
                return None
        return plan

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        if self._fused is not None:
            return self._forward_fused(x, context)
        shape = x.shape
        x = self.layers[0](x)
        if self.context is not None:
            x = x + self.context(context)
        x = x.reshape(-1, x.shape[-1])
        for layer in self.layers[1:]:
            x = layer(x)
        return x.reshape(*shape[:-1], x.shape[-1])

    def _forward_fused(self, x: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        """The same layers as oneDNN linear + ReLU kernels (one pass over the features instead of three)."""
        shape = x.shape
        x = x.reshape(-1, shape[-1])
        for i, (lin, relu) in enumerate(self._fused):
            if i == 0 and self.context is not None:
                # the per-patch context is added in place (bit-identical to the plain layers, a pass fewer)
                y = torch.ops.mkldnn._linear_pointwise(x, lin.weight, lin.bias, "none", [], "")
                y.view(*shape[:-1], -1).add_(self.context(context))
                x = torch.relu_(y) if relu else y
            else:
                x = torch.ops.mkldnn._linear_pointwise(x, lin.weight, lin.bias, "relu" if relu else "none", [], "")
        return x.reshape(*shape[:-1], x.shape[-1])


class QuaternionSTN(nn.Module):
    """PointNet predicting a rotation (as a unit quaternion, identity-initialised) for its input."""

    def __init__(self, dim_in: int = 3, width: int = 64):
        super().__init__()
        self.feat = SharedMLP((dim_in, width, 2 * width))
        self.fc = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(inplace=True), nn.Linear(width, 4))
        nn.init.zeros_(self.fc[-1].weight)
        nn.init.zeros_(self.fc[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x : (B, N, 3) -> (B, 3, 3) rotation matrices."""
        q = self.fc(self.feat(x).amax(dim=1)) + x.new_tensor([1.0, 0.0, 0.0, 0.0])
        return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


class FeatureSTN(nn.Module):
    """PointNet predicting a (C, C) feature transform, identity-initialised."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim
        self.feat = SharedMLP((dim, dim, 2 * dim))
        self.fc = nn.Linear(2 * dim, dim * dim)
        nn.init.zeros_(self.fc.weight)
        nn.init.zeros_(self.fc.bias)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """f : (B, N, C) -> (B, C, C)."""
        m = self.fc(self.feat(f).amax(dim=1)).view(-1, self.dim, self.dim)
        return m + torch.eye(self.dim, dtype=f.dtype, device=f.device)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (B, 4) as (w, x, y, z) -> rotation matrices (B, 3, 3)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).view(-1, 3, 3)


class Prediction(NamedTuple):
    """What the network predicts for a batch of patches.

    weights : (B, S) positive weights of the S = ``scales[-1]`` nearest points
    offsets : (B, S, 3) offsets of those points (row 0, the query point, is zero)
    rotation : (B, 3, 3) the input transformer's rotation (identity when it is off)
    feature_transform : (B, C, C) or None
    ridge : (B, jet_order - 1) the jet's ridge penalties per curved degree, or None (``adaptive_ridge`` off)
    """

    weights: torch.Tensor
    offsets: torch.Tensor
    rotation: torch.Tensor
    feature_transform: torch.Tensor | None
    ridge: torch.Tensor | None = None


class AdaFitNet(nn.Module):
    """Per-point MLP, two Cascaded Scale Aggregation layers, a global feature and a weight/offset head."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if len(cfg.scales) < 1 or list(cfg.scales) != sorted(cfg.scales, reverse=True):
            raise ValueError(f"model scales: expected decreasing neighbourhood sizes, got {cfg.scales}")
        self.cfg = cfg
        d = cfg.csa_dim
        self.point_stn = QuaternionSTN() if cfg.use_point_stn else None
        self.mlp1 = SharedMLP((3,) + tuple(cfg.point_dims[:1]))
        self.feature_stn = FeatureSTN(cfg.point_dims[0]) if cfg.use_feature_stn else None
        self.mlp2 = SharedMLP(tuple(cfg.point_dims))
        c = cfg.point_dims[-1]
        n_csa = len(cfg.scales) - 1 if cfg.use_csa else 0
        self.csa_pool = nn.ModuleList()
        self.csa_point = nn.ModuleList()
        for i in range(n_csa):
            self.csa_pool.append(SharedMLP((c, d)))
            self.csa_point.append(SharedMLP((c, d), context_dim=d * (i + 1)))
            c = d
        self.fine_mlp = SharedMLP((3,) + tuple(cfg.point_dims)) if cfg.use_fine_branch else None
        if self.fine_mlp is not None:
            c += cfg.point_dims[-1]
        self.global_mlp = SharedMLP((c, d))
        self.head = SharedMLP(
            (c,) + tuple(cfg.head_dims) + (4 if cfg.use_offsets else 1,), last_activation=False, context_dim=d * (1 + n_csa)
        )
        nn.init.zeros_(self.head.layers[-1].weight)
        nn.init.zeros_(self.head.layers[-1].bias)
        self.ridge_head = None
        if cfg.adaptive_ridge:
            if cfg.jet_order < 2:
                raise ValueError(f"model.adaptive_ridge: expected a jet of order >= 2 to regularise, got {cfg.jet_order}")
            self.ridge_head = nn.Linear(d * (1 + n_csa), cfg.jet_order - 1)
            nn.init.zeros_(self.ridge_head.weight)
            nn.init.constant_(self.ridge_head.bias, math.log(RIDGE_INIT))

    def fuse_batchnorm_(self) -> AdaFitNet:
        """Fold all BatchNorms into their Linear layers for inference (eval mode only), in place."""
        if self.training:
            raise ValueError("fuse_batchnorm_: expected a model in eval mode, got training mode")
        for m in self.modules():
            if isinstance(m, SharedMLP):
                m.fuse_batchnorm_()
        return self

    @torch.no_grad()
    def use_fused_kernels_(self, *, tol: float = 1e-5) -> bool:
        """Run the folded layers (after :meth:`fuse_batchnorm_`) as oneDNN linear + ReLU kernels on CPU, in place.

        Switched on only where the kernel exists and, on a random batch, gives the plain layers' outputs
        within ``tol``; returns whether it was. Outputs are unchanged; inference is faster (``results/speed.md``).
        """
        mlps = [m for m in self.modules() if isinstance(m, SharedMLP)]
        plans = [m.fused_plan() for m in mlps]
        if self.training or any(p is None for p in plans) or not torch.backends.mkldnn.is_available() \
                or not hasattr(torch.ops.mkldnn, "_linear_pointwise") or next(self.parameters()).device.type != "cpu" \
                or next(self.parameters()).dtype != torch.float32:
            return False
        x = torch.randn(4, self.cfg.scales[0], 3, generator=torch.Generator().manual_seed(0)) * 0.5
        want = self(x)
        for m, plan in zip(mlps, plans):
            m._fused = plan
        try:
            got = self(x)
        except RuntimeError:  # a build without the kernel's CPU implementation
            got = None
        same = got is not None and all(torch.allclose(a, b, atol=tol, rtol=0) for a, b in zip(want[:3], got[:3]))
        if not same:
            for m in mlps:
                m._fused = None
        return same

    #: the dtype the layers run in, set by :meth:`use_bfloat16_`; None: the input's
    _compute_dtype: torch.dtype | None = None

    @torch.no_grad()
    def use_bfloat16_(self) -> AdaFitNet:
        """Run the layers in bfloat16 for inference (eval mode, CPU), in place: the input patches are rounded to
        bfloat16 on entry and the predictions come back in the input's dtype, the weights' sigmoid taken in it.
        Faster where the CPU has bfloat16 dot products; the normals move by hundredths of a degree at the median, a
        tenth on a noisy cloud (``adafit.constants.PRECISIONS``)."""
        if self.training:
            raise ValueError("use_bfloat16_: expected a model in eval mode, got training mode")
        self.to(torch.bfloat16)
        self._compute_dtype = torch.bfloat16
        mlps = [m for m in self.modules() if isinstance(m, SharedMLP) and m._fused is not None]
        if mlps:
            try:  # oneDNN's bfloat16 kernels need AVX-512 or newer; elsewhere the plain layers run in bfloat16
                self(torch.zeros(1, self.cfg.scales[0], 3, dtype=torch.bfloat16))
            except RuntimeError:
                for m in mlps:
                    m._fused = None
        return self

    def forward(self, x: torch.Tensor, *, patch: int | None = None) -> Prediction:
        """x : (B, K, 3) patches in their PCA frame, nearest first, K = ``scales[0]``, or K = ``patch`` points: the
        same layers over the smaller cascade :meth:`ModelConfig.cascade` gives."""
        if self._compute_dtype is not None and x.dtype != self._compute_dtype:
            pred = self.forward(x.to(self._compute_dtype), patch=patch)
            return Prediction(*(None if t is None else t.to(x.dtype) for t in pred))
        cfg = self.cfg
        scales = cfg.cascade(patch)
        b, k, _ = x.shape
        if k != scales[0]:
            raise ValueError(f"AdaFitNet: expected patches of {scales[0]} points, got {k}")
        if not cfg.use_csa:
            x = x[:, : scales[-1]]
        rot = torch.eye(3, dtype=x.dtype, device=x.device).expand(b, 3, 3)
        if self.point_stn is not None:
            rot = self.point_stn(x)
            x = x @ rot
        # Features are point-major, (N, B, C): the nearest points of a smaller scale are then a contiguous
        # prefix and the max over points a reduction over the leading dimension (no copies; same values).
        xp = x.transpose(0, 1).contiguous()
        f = self.mlp1(xp)
        ft = None
        if self.feature_stn is not None:
            ft = self.feature_stn(f.transpose(0, 1))
            f = torch.einsum("nbc,bcd->nbd", f, ft)
        f = self.mlp2(f)
        pooled = []
        for i, (pool, point) in enumerate(zip(self.csa_pool, self.csa_point)):
            g = pool(f.amax(dim=0))  # (B, d): the current scale, pooled
            pooled.append(g)
            f = point(f[: scales[i + 1]], torch.cat(pooled, dim=-1))
        s = f.shape[0]
        if self.fine_mlp is not None:
            fine = xp[:s]
            radius = fine[-1].norm(dim=-1).clamp_min(torch.finfo(x.dtype).tiny)  # nearest first: the last is the farthest
            f = torch.cat([f, self.fine_mlp(fine / radius[None, :, None])], dim=-1)
        g = self.global_mlp(f.amax(dim=0))
        context = torch.cat([g] + pooled, dim=-1)
        out = self.head(f, context).transpose(0, 1)  # (B, S, 4 or 1)
        # in at least single precision: bfloat16 would round the weights' floor away
        weights = torch.sigmoid(out[..., 0].to(torch.promote_types(out.dtype, torch.float32))) + cfg.weight_eps
        if cfg.use_offsets:
            offsets = out[..., 1:4].clone(memory_format=torch.contiguous_format)
            offsets[:, 0] = 0.0
        else:
            offsets = torch.zeros(b, s, 3, dtype=x.dtype, device=x.device)
        ridge = None
        if self.ridge_head is not None:
            ridge = self.ridge_head(context).clamp(*RIDGE_LOG_RANGE).exp()
        return Prediction(weights, offsets, rot, ft, ridge)
