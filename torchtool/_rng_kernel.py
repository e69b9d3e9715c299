"""The streams' uniform draws (:mod:`torchtool.rng`) as one numba loop, for CPU tensors.

:meth:`torchtool.rng.RandomStreams.uniform` computes its hash with some forty small torch operations per call, which
at A = 500 cost about 0.2 ms each time, and the learner calls it twice per iteration. This loop gives the same bits
(the hash is integer arithmetic modulo 2^64, done here in uint64, and the conversion to float64 is exact) in one call.
``tests/test_rng.py`` checks it against the torch operations bit for bit. In the learner it saves 2–5 % of an
iteration (experiments/README.md, "The random draws in one loop, and the reference learner interleaved"). The
constants are read from :mod:`torchtool.rng` when this module is first imported; they define every stream, so they
never change.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch

from torchtool import rng

_U = np.uint64
_GOLDEN = _U(rng._GOLDEN % (1 << 64))
_MIX1 = _U(rng._MIX1 % (1 << 64))
_MIX2 = _U(rng._MIX2 % (1 << 64))
_INDEX_SALT = _U(rng._INDEX_SALT % (1 << 64))
_UNIT = 2.0**-53


@nb.njit(inline="always")
def _mix(x):
    """:func:`torchtool.rng._mix` on uint64 (wrapping arithmetic, logical shifts)."""
    x = x + _GOLDEN
    x = (x ^ (x >> _U(30))) * _MIX1
    x = (x ^ (x >> _U(27))) * _MIX2
    return x ^ (x >> _U(31))


@nb.njit(cache=True)
def _uniform(seeds, counter, salt, out):
    """out[a, i] = the uniform draw i of agent a: seeds, counter (A,) int64, salt the purpose's int64, out (A, num)."""
    salt_bits = _U(salt)
    for a in range(out.shape[0]):
        key = _mix(_mix(_U(seeds[a]) ^ _mix(_U(counter[a]))) + salt_bits)
        for i in range(out.shape[1]):
            out[a, i] = np.float64(_mix(key ^ (_U(i) * _INDEX_SALT)) >> _U(11)) * _UNIT


def uniform(seeds: torch.Tensor, counter: torch.Tensor, salt: int, num: int) -> torch.Tensor:
    """(A, num) float64 uniform draws for CPU ``seeds`` and ``counter`` (A,) int64 and a purpose's ``salt``."""
    out = torch.empty((seeds.shape[0], num), dtype=torch.float64, device=seeds.device)
    _uniform(seeds.contiguous().numpy(), counter.contiguous().numpy(), salt, out.numpy())
    return out
