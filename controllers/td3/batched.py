"""G multilayer perceptrons of one architecture as stacked tensors: the networks of the population trainer.

The weights of G networks live in one flat float32 tensor. Each layer is two views of it, the
weight ``W`` of shape (G, n_in, n_out) (``torch.nn.Linear.weight`` transposed, so a layer is
``h @ W + b``) and the bias ``b`` of shape (G, 1, n_out); activations are (G, N, width). A layer is
one ``torch.bmm`` for all G networks. Gradients, Adam moments and target networks use the same flat
layout, so an optimiser step or a Polyak update is a handful of element-wise kernels for all agents
at once, and because Adam and Polyak act element by element the networks stay independent.

The forward and backward passes are written out by hand into preallocated buffers instead of going
through autograd: the networks are tiny (16-32-16), so the per-kernel overhead of autograd and of
allocating (G, N, width) tensors would otherwise dominate the arithmetic. The backward formulas are
the ones autograd applies (``threshold_backward`` for ReLU, ``tanh_backward`` for tanh); the tests
check them against ``torch.nn.Sequential`` and against an SB3 update.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from itertools import pairwise

import numpy as np
import torch
from torch import Tensor


def parameter_count(count: int, sizes: Sequence[int]) -> int:
    """Number of floats of ``count`` networks with layer sizes ``sizes`` = (n_in, h_1, ..., n_out)."""
    return count * sum((i + 1) * o for i, o in pairwise(sizes))


def layer_views(flat: Tensor, count: int, sizes: Sequence[int]) -> list[tuple[Tensor, Tensor]]:
    """The ``(W, b)`` views of each layer of a flat tensor: W (G, n_in, n_out), b (G, 1, n_out)."""
    if flat.shape != (parameter_count(count, sizes),):
        raise ValueError(f"flat tensor of shape {tuple(flat.shape)} does not hold {count} nets of {sizes}")
    views, start = [], 0
    for i, o in pairwise(sizes):
        w = flat[start : start + count * i * o]
        # A single-output layer is stored row-major as (G, 1, n_in): see _linear_out.
        w = w.view(count, 1, i).transpose(1, 2) if o == 1 else w.view(count, i, o)
        start += count * i * o
        b = flat[start : start + count * o].view(count, 1, o)
        start += count * o
        views.append((w, b))
    return views


class MLPStack:
    """G networks ``n_in -> h_1 -> ... -> n_out`` (ReLU between layers, none after the last).

    Parameters
    ----------
    count : int
        Number of networks G.
    sizes : sequence of int
        ``(n_in, h_1, ..., n_out)``.

    Attributes
    ----------
    flat : Tensor, shape (parameter_count,)
        All weights; :attr:`layers` are views of it.
    layers : list of (Tensor, Tensor)
        Per layer, W (G, n_in, n_out) and b (G, 1, n_out).
    """

    def __init__(self, count: int, sizes: Sequence[int]) -> None:
        self.count, self.sizes = count, tuple(sizes)
        self.flat = torch.zeros(parameter_count(count, sizes))
        self.layers = layer_views(self.flat, count, sizes)

    def __getstate__(self) -> dict[str, object]:
        # The layers are views of ``flat``: pickle the flat tensor only and make them again.
        return {"count": self.count, "sizes": self.sizes, "flat": self.flat}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__init__(state["count"], state["sizes"])  # type: ignore[misc]
        self.flat.copy_(state["flat"])  # type: ignore[arg-type]

    def like(self) -> MLPStack:
        """A zero-filled stack of the same shape (for gradients, targets)."""
        return MLPStack(self.count, self.sizes)

    def narrow(self, start: int, length: int) -> list[tuple[Tensor, Tensor]]:
        """Layer views of the networks ``start ... start + length - 1`` only."""
        return [(w[start : start + length], b[start : start + length]) for w, b in self.layers]

    def set_linear(self, index: int, linears: Sequence[torch.nn.Linear]) -> None:
        """Copy the layers of ``torch.nn.Linear`` modules (in order) into network ``index``."""
        for (w, b), lin in zip(self.layers, linears, strict=True):
            w[index].copy_(lin.weight.detach().T)
            b[index, 0].copy_(lin.bias.detach())

    def linear_state(self, index: int) -> list[tuple[Tensor, Tensor]]:
        """``(weight (n_out, n_in), bias (n_out,))`` of each layer of network ``index``, as copies."""
        return [(w[index].T.clone(), b[index, 0].clone()) for w, b in self.layers]


class Workspace:
    """Preallocated activations and gradients of G networks on N samples each.

    ``z[k]`` (G, N, width_k) holds layer ``k``'s output (after the ReLU on hidden layers); ``dz[k]``,
    for hidden layers only, the gradient of the loss with respect to layer ``k``'s pre-activation.
    """

    def __init__(self, count: int, samples: int, sizes: Sequence[int]) -> None:
        self.z = [torch.empty(count, samples, w) for w in sizes[1:]]
        self.dz = [torch.empty(count, samples, w) for w in sizes[1:-1]]

    def narrow(self, start: int, length: int) -> Workspace:
        """The buffers of networks ``start ... start + length - 1`` (views, no copy)."""
        view = copy.copy(self)
        view.z = [z[start : start + length] for z in self.z]
        view.dz = [d[start : start + length] for d in self.dz]
        return view


def forward(layers: Sequence[tuple[Tensor, Tensor]], x: Tensor, ws: Workspace) -> Tensor:
    """Outputs of G networks on their inputs, written into ``ws``.

    Parameters
    ----------
    layers : sequence of (W (G, n_in, n_out), b (G, 1, n_out))
    x : Tensor, shape (S, N, n_in)
        Inputs; G must be a multiple of S, and networks ``r S ... r S + S - 1`` all read ``x`` (the
        twin critics of S agents share their minibatch). Any strides with unit last stride.
    ws : Workspace
        Buffers for G networks and N samples.

    Returns
    -------
    Tensor, shape (G, N, n_out)
        ``ws.z[-1]``: the output of the last (linear) layer.
    """
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        z = ws.z[k]
        if k == 0:
            _replicated_bmm(x, w, z)
        elif w.shape[2] == 1:
            _linear_out(ws.z[k - 1], w, z)
        else:
            torch.bmm(ws.z[k - 1], w, out=z)
        if k < last:
            # relu(z + b) in one pass; the same bits as ``z.add_(b).relu_()``, several times faster
            # with b broadcast along the samples (the kernel behind torch.jit's add-relu fusion).
            torch.ops.aten._add_relu_.Tensor(z, b)
        else:
            z.add_(b)
    return ws.z[-1]


def backward(
    layers: Sequence[tuple[Tensor, Tensor]],
    x: Tensor,
    ws: Workspace,
    grad_out: Tensor,
    grads: Sequence[tuple[Tensor, Tensor]] | None,
    input_rows: slice | None = None,
    grad_input: Tensor | None = None,
) -> None:
    """Back-propagate ``grad_out`` through the pass that :func:`forward` left in ``ws``.

    Parameters
    ----------
    layers, x, ws
        As given to :func:`forward`.
    grad_out : Tensor, shape (G, N, n_out)
        Gradient of the loss with respect to the outputs.
    grads : sequence of (Tensor, Tensor) or None
        Views shaped like ``layers`` that receive the weight gradients (overwritten, not
        accumulated); ``None`` skips them (a pass only needed for its input gradient).
    input_rows, grad_input : slice, Tensor (G, N, len(input_rows)), optional
        If given, the gradient with respect to the input columns ``input_rows`` is written into
        ``grad_input`` (the actor's action, seen through the critic).
    """
    d = grad_out
    for k in range(len(layers) - 1, -1, -1):
        w = layers[k][0]
        single = k > 0 and w.shape[2] == 1
        if grads is not None:
            gw, gb = grads[k]
            torch.sum(d, dim=1, keepdim=True, out=gb)
            if k == 0:
                _replicated_bmm(x.transpose(1, 2), d, gw)
            elif single:
                _linear_out(ws.z[k - 1].transpose(1, 2), d, gw)
            else:
                torch.bmm(ws.z[k - 1].transpose(1, 2), d, out=gw)
        if k > 0:
            dh = ws.dz[k - 1]
            if single:  # an outer product: cheaper element-wise than as a matrix product
                torch.mul(d, w.transpose(1, 2), out=dh)
            else:
                torch.bmm(d, w.transpose(1, 2), out=dh)
            torch.ops.aten.threshold_backward.grad_input(dh, ws.z[k - 1], 0.0, grad_input=dh)
            d = dh
        elif grad_input is not None and input_rows is not None:
            torch.bmm(d, w[:, input_rows, :].transpose(1, 2), out=grad_input)


def _linear_out(a: Tensor, w: Tensor, out: Tensor) -> None:
    # ``out (G, M, 1) = a (G, M, K) @ w (G, K, 1)``, computed transposed as ``(G, 1, K) @ (G, K, M)``
    # into the same memory: with one output column MKL's batched GEMM is 2-4x faster that way round.
    torch.bmm(w.transpose(1, 2), a.transpose(1, 2), out=out.view(out.shape[0], 1, out.shape[1]))


def _replicated_bmm(a: Tensor, b: Tensor, out: Tensor) -> None:
    # ``a`` is shared by the replicas stacked along the leading axis of ``b`` and ``out``.
    s = a.shape[0]
    if b.shape[0] == s:
        torch.bmm(a, b, out=out)
        return
    for r in range(b.shape[0] // s):
        torch.bmm(a, b[r * s : (r + 1) * s], out=out[r * s : (r + 1) * s])


class Adam:
    """``torch.optim.Adam`` (defaults, no weight decay) on one flat tensor: the update SB3 runs.

    The arithmetic is that of torch's single-tensor implementation, which is what SB3's optimisers
    execute on the CPU: ``m <- lerp(m, g, 1 - beta1)``, ``v <- beta2 v + (1 - beta2) g^2``,
    ``p <- p - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)``. One step count serves
    the whole tensor, as one optimiser step serves all parameters of an SB3 network.
    """

    def __init__(
        self, param: Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.param, self.lr, self.betas, self.eps = param, float(lr), betas, eps
        self.exp_avg = torch.zeros_like(param)
        self.exp_avg_sq = torch.zeros_like(param)
        self._denom = torch.empty_like(param)
        # numpy views of the same memory, for the square root (see :meth:`step`).
        self._exp_avg_sq_np, self._denom_np = self.exp_avg_sq.numpy(), self._denom.numpy()
        self.steps = 0

    def step(self, grad: Tensor) -> None:
        """Apply one update with gradient ``grad`` (shaped like the parameter)."""
        beta1, beta2 = self.betas
        self.steps += 1
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        # torch keeps the step count as a float32 tensor and reads it back as a Python float.
        t = float(self.steps)
        bias_correction2_sqrt = (1 - beta2**t) ** 0.5
        # numpy's square root is IEEE correctly rounded; torch's vectorised CPU one is not (1 ulp off
        # on ~0.5 % of entries) and, measured here, is 5-20x slower on vectors that hold exact zeros,
        # which the moments of dead ReLU units are.
        np.sqrt(self._exp_avg_sq_np, out=self._denom_np)
        self._denom.div_(bias_correction2_sqrt).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, self._denom, value=-(self.lr / (1 - beta1**t)))


def polyak(target: Tensor, source: Tensor, tau: float) -> None:
    """``target <- (1 - tau) target + tau source`` in place, in the order of SB3's ``polyak_update``."""
    target.mul_(1 - tau)
    torch.add(target, source, alpha=tau, out=target)
