"""Networks and optimizers of several seeds stacked along a leading axis (seed batching).

K seeds' copies of one MLP live in one flat leaf tensor of shape (K, copies * P); a forward
pass is one `torch.baddbmm` per layer over the stacked weights, so one op serves every seed
(small networks on a CPU are per-op-overhead bound, so K seeds cost little more than one).
Seeds never mix: each output row of seed k depends on seed k's weights and inputs only, and
the losses are summed over seeds, so each seed's gradient is its own loss's gradient.

`StackedAdam` is Adam (Kingma & Ba 2015, PyTorch's formulation) with one step count per seed,
so a seed can skip a step (a warming-up or finished seed, a diverged one) without its moments
or bias correction moving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from torch import nn


@dataclass(frozen=True)
class _Layer:
    weight: int  # offset of the (in, out) weight in a copy's flat parameters
    bias: int
    fan_in: int
    fan_out: int


class StackedMLP:
    """`copies` MLPs per seed (SAC's twin critics: 2), ReLU between layers, none after the last;
    seed k's copy c is row k * copies + c of `flat.view(-1, P)`."""

    def __init__(self, sizes: list[int], seeds: int, copies: int = 1) -> None:
        self.sizes, self.seeds, self.copies = list(sizes), seeds, copies
        layers, offset = [], 0
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            layers.append(_Layer(offset, offset + fan_in * fan_out, fan_in, fan_out))
            offset += fan_in * fan_out + fan_out
        self.layers, self.size = layers, offset
        # The first layer's weight and bias as one piece ([x, 1] times [W; b]), then each
        # further layer's weight and bias.
        first = layers[0]
        self._pieces = [(first.fan_in + 1) * first.fan_out]
        self._pieces += [n for a in layers[1:] for n in (a.fan_in * a.fan_out, a.fan_out)]
        self.flat = th.zeros(seeds, copies * offset, requires_grad=True)

    def forward(self, x: th.Tensor, flat: th.Tensor | None = None, ones: bool = False) -> th.Tensor:
        """(K * copies, B, in) -> (K * copies, B, out); `flat` stands in for the parameters
        (e.g. detached ones). `ones`: x already ends with a column of ones (`with_ones`).

        The first layer multiplies [x, 1] by its weight with the bias as one more row (the
        layout stores a layer's bias right after its weight): one `bmm`, where a narrow input
        and a separate bias cost about twice as much. A narrow layer goes through `_narrow`."""
        params = (self.flat if flat is None else flat).view(-1, self.size)
        # One split, not a slice per tensor: its backward is one concatenation of the gradients.
        pieces = params.split(self._pieces, dim=1)
        first = self.layers[0]
        x = x if ones else with_ones(x)
        x = th.bmm(x, pieces[0].view(-1, first.fan_in + 1, first.fan_out))
        for i, layer in enumerate(self.layers[1:], start=1):
            x = x.relu_()  # in place: the matrix products' backward does not read their output
            w = pieces[2 * i - 1].view(-1, layer.fan_in, layer.fan_out)
            bias = pieces[2 * i].unsqueeze(1)
            x = _narrow(x, w, bias) if layer.fan_out < _NARROW else th.baddbmm(bias, x, w)
        return x

    def load(self, seed: int, copy: int, linears: list[nn.Linear]) -> None:
        """Copy the weights of a torch MLP (its Linear layers in order) into one slot."""
        self._check(linears)
        with th.no_grad():
            row = self.flat[seed].view(self.copies, self.size)[copy]
            for layer, linear in zip(self.layers, linears, strict=True):
                row[layer.weight : layer.bias] = linear.weight.T.reshape(-1)
                row[layer.bias : layer.bias + layer.fan_out] = linear.bias

    def store(self, seed: int, copy: int, linears: list[nn.Linear]) -> None:
        """The inverse of `load`: write one slot's weights into a torch MLP."""
        self._check(linears)
        with th.no_grad():
            row = self.flat[seed].view(self.copies, self.size)[copy]
            for layer, linear in zip(self.layers, linears, strict=True):
                weight = row[layer.weight : layer.bias].view(layer.fan_in, layer.fan_out)
                linear.weight.copy_(weight.T)
                linear.bias.copy_(row[layer.bias : layer.bias + layer.fan_out])

    def _check(self, linears: list[nn.Linear]) -> None:
        shapes = [(lin.in_features, lin.out_features) for lin in linears]
        expected = [(layer.fan_in, layer.fan_out) for layer in self.layers]
        if shapes != expected:
            raise ValueError(f"layers {shapes} do not match the stacked MLP's {expected}")


_NARROW = 16  # a layer with fewer outputs than this goes through `_narrow`


def _narrow(x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """bias + x @ weight for a narrow weight (N, C, O), O < _NARROW, the fast way round on a
    CPU. MKL's batched product, and autograd's products in its backward pass, are several times
    slower for a narrow O than for the same product transposed: O = 1 (a critic's last layer)
    is a multiply and a row sum (its backward a broadcast multiply and a column sum, where
    `bmm` takes 8-10x longer on the outer product), a wider O the transposed product
    (weight^T x^T)^T (3-4x faster, and so are its backward's products)."""
    if weight.shape[2] == 1:
        return (x * weight.transpose(1, 2)).sum(dim=2, keepdim=True) + bias
    if x.requires_grad:  # the transposed product's input gradient is transposed, which the
        x.register_hook(th.Tensor.contiguous)  # ReLU's backward reads 10-30x slower
    product = th.baddbmm(bias.transpose(1, 2), weight.transpose(1, 2), x.transpose(1, 2))
    return product.transpose(1, 2)


def with_ones(x: th.Tensor) -> th.Tensor:
    """x with a column of ones appended (the first layer's bias input)."""
    return th.cat([x, x.new_ones(()).expand(*x.shape[:-1], 1)], dim=-1)


class StackedAdam:
    """Adam over (K, ...) parameters with a step count per seed; `step(active)` moves only the
    active seeds (a bool tensor of shape (K,); None: all). Each seed's row is one tensor of
    PyTorch's fused Adam kernel (`torch._fused_adam_`, the kernel of `Adam(fused=True)`), so a
    step is one pass over the parameters and a skipped seed is simply not in the lists."""

    def __init__(
        self,
        params: list[th.Tensor],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.exp_avg = [th.zeros_like(p) for p in params]
        self.exp_avg_sq = [th.zeros_like(p) for p in params]
        # One step tensor per seed (the kernel reads it in double precision).
        self._steps = [th.zeros(()) for _ in range(len(params[0]))]
        self._view_rows()

    def _view_rows(self) -> None:
        self._rows = [
            (p.detach().unbind(0), m.unbind(0), v.unbind(0))
            for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True)
        ]

    # Pickled (a training snapshot), a view is a copy of its own: the rows are made again.
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_rows"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._view_rows()

    @property
    def steps(self) -> th.Tensor:
        """(K,) steps taken by each seed."""
        return th.stack(self._steps).double()

    def step(self, active: th.Tensor | None = None) -> None:
        seeds = range(len(self._steps)) if active is None else active.nonzero()[:, 0].tolist()
        if not seeds:
            return
        steps = [self._steps[k] for k in seeds]
        beta1, beta2 = self.betas
        with th.no_grad():
            th._foreach_add_(steps, 1.0)
            for p, (p_rows, m_rows, v_rows) in zip(self.params, self._rows, strict=True):
                g_rows = p.grad.unbind(0)
                th._fused_adam_(
                    [p_rows[k] for k in seeds],
                    [g_rows[k] for k in seeds],
                    [m_rows[k] for k in seeds],
                    [v_rows[k] for k in seeds],
                    [],
                    steps,
                    lr=self.lr,
                    beta1=beta1,
                    beta2=beta2,
                    weight_decay=0.0,
                    eps=self.eps,
                    amsgrad=False,
                    maximize=False,
                )


class Members:
    """Rows of a batch grouped by the seed (member) they belong to, padded to one (K, B, ...)
    tensor: `pad(x)` places row i at (member[i], position within its member), `unpad(y)` reads
    the rows back in their original order."""

    def __init__(self, member: np.ndarray, seeds: int) -> None:
        member = np.asarray(member, dtype=np.int64)
        self.counts = np.bincount(member, minlength=seeds)
        order = np.argsort(member, kind="stable")
        starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        position = np.empty(len(member), dtype=np.int64)
        position[order] = np.arange(len(member)) - np.repeat(starts, self.counts)
        self.member, self.position = member, position
        self.seeds, self.width = seeds, int(self.counts.max(initial=0))
        self._index = (th.as_tensor(member), th.as_tensor(position))

    def rows(self, k: int) -> np.ndarray:
        return np.flatnonzero(self.member == k)

    def pad(self, x: th.Tensor) -> th.Tensor:
        out = x.new_zeros((self.seeds, self.width, *x.shape[1:]))
        out[self._index] = x
        return out

    def unpad(self, y: th.Tensor) -> th.Tensor:
        return y[self._index]
