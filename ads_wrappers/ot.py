"""Optimal-transport proxy rewards of an episode against a set of demos.

For an agent episode :math:`x_1..x_n` and an expert demo :math:`y_1..y_m` with cost
:math:`C_{ij} = c(x_i, y_j)` (float64, :func:`ads_wrappers.costs.pairwise_costs`), entropic OT with
uniform marginals :math:`a = 1/n`, :math:`b = 1/m` finds the plan

.. math::
    P = \\operatorname{diag}(u)\\, K \\operatorname{diag}(v), \\quad K = e^{-C/\\varepsilon},

by alternating :math:`v \\leftarrow b / K^T u` and :math:`u \\leftarrow a / K v` (Sinkhorn-Knopp,
the same iteration order and initialisation :math:`u = 1/n` as POT's ``ot.sinkhorn``). With
:math:`\\varepsilon = 0.01` the kernel :math:`K` underflows (``exp(-200)`` for a cosine cost of 2),
so the scalings are absorbed into log-potentials whenever they leave a safe range
(:func:`ads_wrappers.sinkhorn.sinkhorn_stabilized`). The reward of frame :math:`i` is
:math:`r_i = -s \\sum_j C_{ij} P_{ij}` against the demo whose total reward is largest.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ads_wrappers.costs import Metric, check_metric, pairwise_costs, torch_pairwise_costs
from ads_wrappers.rewards import OTReward


def pad_demos(features: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack demos of different lengths into ``(N, L, d)`` (zero padded) and their lengths ``(N,)``."""
    lengths = torch.tensor([len(f) for f in features], dtype=torch.long)
    out = features[0].new_zeros((len(features), int(lengths.max()), features[0].shape[-1]))
    for i, f in enumerate(features):
        out[i, : len(f)] = f
    return out, lengths


@dataclass
class OTResult:
    """Output of :meth:`OTRewarder.compute` for one episode.

    :param frame_rewards: unscaled reward of every frame against the matched demo, ``(n,)``
    :param demo_index: index of the matched demo (largest total reward)
    :param demo_scores: total unscaled reward against each demo, ``(N,)``
    :param costs: episode x demo costs, float64 ``(N, n, L)``, ``inf`` in padded demo columns
    """

    frame_rewards: np.ndarray
    demo_index: int
    demo_scores: np.ndarray
    costs: np.ndarray


class OTRewarder:
    """Per-frame OT proxy rewards of an episode against a fixed set of demos, in one batched call.

    :param demo_features: one ``(T_i, d)`` array or tensor per demo (lengths may differ)
    :param metric: ``"euclidean"`` (default, as ``ProgressRecognizer`` and ``ADSRewardWrapper``'s ``"auto"``
        on state vectors) or ``"cosine"`` (``"auto"``'s choice for encoder features)
    :param epsilon: entropic regularisation of Sinkhorn (reference: 0.01)
    :param n_iters: Sinkhorn iterations (reference: 100)
    :param device: torch device for costs and Sinkhorn
    :param dtype: floating type of the Sinkhorn iterations (float64 keeps POT-level agreement)

    Example::

        >>> import numpy as np
        >>> t = np.linspace(0.0, 1.0, 5)[:, None]
        >>> rewarder = OTRewarder([np.hstack([t, t]), np.hstack([t, -t])], metric="euclidean")
        >>> result = rewarder.compute(np.hstack([t, t]) + 0.01)  # follows demo 0, 0.01 off in x and y
        >>> result.demo_index, len(result.frame_rewards), result.costs.shape, result.costs.dtype
        (0, 5, (2, 5, 5), dtype('float64'))
        >>> round(float(result.frame_rewards.sum()), 4)  # frame i matched to frame i: -5 * sqrt(2) * 0.01 / 5
        -0.0141
    """

    def __init__(
        self,
        demo_features: Sequence[np.ndarray | torch.Tensor],
        metric: Metric = "euclidean",
        epsilon: float = 0.01,
        n_iters: int = 100,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        check_metric(metric)
        if len(demo_features) == 0:
            raise ValueError("No demo features: pass at least one demo.")
        if epsilon <= 0 or n_iters < 1:
            raise ValueError(f"Need epsilon > 0 and n_iters >= 1, got epsilon={epsilon}, n_iters={n_iters}.")
        self.metric: Metric = metric
        self.epsilon = float(epsilon)
        self.n_iters = int(n_iters)
        self.device = torch.device(device)
        self.dtype = dtype
        feats = [torch.as_tensor(np.asarray(f, dtype=np.float32)).reshape(len(f), -1) for f in demo_features]
        dims = {f.shape[1] for f in feats}
        if len(dims) != 1:
            raise ValueError(f"Demo features have different dimensions {sorted(dims)}: encode all demos alike.")
        demos, lengths = pad_demos(feats)
        self.demo_features = demos.to(self.device)  # (N, L, d), float32
        self.demo_lengths = lengths.to(self.device)
        self.feature_dim = int(demos.shape[-1])
        # one copy of the demo features (float32); costs are computed from it in float64 (pairwise_costs)
        self._flat = self.demo_features.reshape(-1, self.feature_dim)  # (N*L, d) view
        pad = (torch.arange(demos.shape[1]) >= lengths.unsqueeze(1)).unsqueeze(1).numpy()  # (N, 1, L)
        self._pad = pad if pad.any() else None  # padded demo columns (demos shorter than the longest)

    def demo_feature_list(self) -> list[torch.Tensor]:
        """Each demo's ``(T_i, d)`` float32 features, as views of the rewarder's one copy."""
        return [self.demo_features[i, :n] for i, n in enumerate(self.demo_lengths.tolist())]

    @property
    def num_demos(self) -> int:
        return int(self.demo_features.shape[0])

    def costs(self, features: np.ndarray | torch.Tensor, pad_value: float = np.inf) -> torch.Tensor:
        """Cost matrices ``(N, n, L)`` of an episode's ``(n, d)`` features against every demo.

        :param features: ``(n, d)`` episode features
        :param pad_value: value in the columns past each demo's length
        """
        x = torch.as_tensor(features, dtype=torch.float32, device=self.device).reshape(len(features), -1)
        if x.shape[1] != self.feature_dim:
            raise ValueError(
                f"Episode features have dimension {x.shape[1]}, demos {self.feature_dim}: "
                "use the same encoder and observation type for both."
            )
        n, (num, length) = len(x), self.demo_features.shape[:2]
        if self.device.type == "cpu":
            c = pairwise_costs(x.numpy(), self._flat.numpy(), self.metric)  # (n, N*L) float64
            c = np.ascontiguousarray(c.reshape(n, num, length).transpose(1, 0, 2))
            if self._pad is not None:
                np.copyto(c, pad_value, where=np.broadcast_to(self._pad, c.shape))
            return torch.from_numpy(c if self.dtype == torch.float64 else c.astype(np.float32))
        on_device = torch_pairwise_costs(x, self._flat, self.metric).to(self.dtype)
        pad = (torch.arange(length, device=self.device) >= self.demo_lengths.unsqueeze(1)).unsqueeze(1)
        return on_device.view(n, num, length).transpose(0, 1).masked_fill(pad, pad_value)

    @torch.no_grad()
    def compute(self, features: np.ndarray | torch.Tensor) -> OTResult:
        """OT rewards of an episode's frames against the closest demo: the pipeline training runs
        (:meth:`costs` against every demo, then the :class:`~ads_wrappers.rewards.OTReward` source, as
        :meth:`ADSRewardWrapper.relabel <ads_wrappers.wrapper.ADSRewardWrapper.relabel>` does).

        :param features: ``(n, d)`` features of the episode's frames (n >= 1)
        :return: :class:`OTResult` with unscaled rewards
        """
        if len(features) < 1:
            raise ValueError("An episode needs at least one frame to be rewarded.")
        costs = self.costs(features, pad_value=np.inf).cpu().numpy().astype(np.float64, copy=False)
        source = OTReward(self.epsilon, self.n_iters, self.device, self.dtype)
        result = source(costs, self.demo_lengths.cpu().numpy())
        return OTResult(result.frame_rewards, result.demo_index, result.demo_scores, costs)
