"""The kernels' prefetch hint: it reaches the machine code as a prefetch, changes no value, and refuses what it cannot
address."""

import numba as nb
import numpy as np
import pytest
from numba.core.errors import TypingError

from torchtool.models._prefetch import prefetch, prefetch_range


@nb.njit
def _sum_prefetching(values, ahead):
    """values.sum(), asking for the element ``ahead`` positions on at each step."""
    flat = values.ravel()
    total = flat[0] * 0
    for i in range(flat.shape[0]):
        prefetch(values, min(i + ahead, flat.shape[0] - 1))
        total += flat[i]
    return total


@nb.njit
def _sum_after_ranges(values, width):
    """values.sum(), after asking for every run of ``width`` consecutive elements (the last one shorter)."""
    flat = values.ravel()
    for begin in range(0, flat.shape[0], width):
        prefetch_range(values, begin, min(begin + width, flat.shape[0]))
    return flat.sum()


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32, np.int64, np.int8])
def test_prefetch_changes_no_value(dtype):
    values = np.arange(3 * 5 * 7).reshape(3, 5, 7).astype(dtype)
    for ahead in (0, 1, 16, 1000):
        assert _sum_prefetching(values, ahead) == values.sum()
    for width in (1, 7, 16, 100, 105):
        assert _sum_after_ranges(values, width) == values.sum()


def test_prefetch_is_compiled_to_llvm_prefetch():
    values = np.zeros(8, np.float32)
    _sum_prefetching(values, 4)
    ir = "".join(_sum_prefetching.inspect_llvm().values())
    assert "call void @llvm.prefetch" in ir


def test_prefetch_refuses_non_contiguous_arrays_and_non_integer_positions():
    @nb.njit
    def ask(values, flat):
        prefetch(values, flat)

    with pytest.raises(TypingError, match="C-contiguous"):
        ask(np.zeros((4, 4), np.float32).T, 0)
    with pytest.raises(TypingError, match="integer position"):
        ask(np.zeros(4, np.float32), 1.5)
