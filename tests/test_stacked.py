"""Stacked networks (btbench.sb3.stacked): the fast products give plain products' values and
gradients."""

import pytest
import torch as th

from btbench.sb3.stacked import StackedMLP


def plain_forward(mlp: StackedMLP, x: th.Tensor, flat: th.Tensor) -> th.Tensor:
    """The stacked MLP layer by layer with one `th.matmul` each, from the documented layout:
    copy c of seed k is row k * copies + c of flat.view(-1, P), a layer's (in, out) weight at
    its offset and its bias right after."""
    params = flat.view(-1, mlp.size)
    for i, layer in enumerate(mlp.layers):
        weight = params[:, layer.weight : layer.bias].view(-1, layer.fan_in, layer.fan_out)
        bias = params[:, layer.bias : layer.bias + layer.fan_out].unsqueeze(1)
        x = th.matmul(x.relu() if i else x, weight) + bias
    return x


@pytest.mark.parametrize("out", [1, 4, 32])  # a critic's head, an actor's, a wide one
def test_stacked_mlp_values_and_gradients_equal_plain_products(out):
    th.manual_seed(0)
    mlp = StackedMLP([11, 64, 64, out], seeds=3, copies=2)
    with th.no_grad():
        mlp.flat.normal_(0.0, 0.3)
    x = th.randn(6, 256, 11, requires_grad=True)
    weights = th.randn(6, 256, out)  # a loss that weighs every output differently

    y = mlp.forward(x)
    (y * weights).sum().backward()
    fast = y.detach(), x.grad.clone(), mlp.flat.grad.clone()

    x.grad, mlp.flat.grad = None, None
    y = plain_forward(mlp, x, mlp.flat)
    (y * weights).sum().backward()
    plain = y.detach(), x.grad, mlp.flat.grad

    names = ("output", "input gradient", "parameter gradient")
    for name, a, b in zip(names, fast, plain, strict=True):
        assert a.shape == b.shape, name
        assert th.allclose(a, b, rtol=1e-4, atol=1e-4), f"{name}: {(a - b).abs().max():.2e}"
    assert fast[2].abs().sum() > 0  # the gradient reached the parameters
