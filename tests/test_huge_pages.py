"""Huge pages for the large buffers: the same values as torch.full, and (on Linux with THP) pages eligible for them."""

from __future__ import annotations

import mmap
from pathlib import Path

import pytest
import torch

from torchtool import huge_pages
from torchtool.memory import SampleMemory
from torchtool.recorded import Stored

_MODE = Path("/sys/kernel/mm/transparent_hugepage/enabled")


def _thp_mode() -> str | None:
    """The system's transparent-huge-page setting ("always", "madvise", "never"), None where there is none."""
    if huge_pages._MADVISE is None or not _MODE.exists():
        return None
    text = _MODE.read_text()
    return text[text.index("[") + 1 : text.index("]")]


needs_thp = pytest.mark.skipif(_thp_mode() in (None, "never"), reason="no transparent huge pages on this system")


def _eligible(tensor: torch.Tensor) -> bool:
    """Whether the kernel may back the middle of a tensor's memory with huge pages (/proc/self/smaps THPeligible)."""
    middle = tensor.data_ptr() + tensor.numel() * tensor.element_size() // 2
    inside = False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()[0]
        if "-" in head and not head.endswith(":"):
            start, stop = (int(bound, 16) for bound in head.split("-"))
            inside = start <= middle < stop
        elif inside and head == "THPeligible:":
            return line.split()[1] == "1"
    raise AssertionError("the tensor's memory is not in /proc/self/smaps")


@pytest.mark.parametrize(
    ("shape", "fill", "dtype"),
    [
        ((3, 5), 1.0e15, torch.float32),
        ((500, 6, 2000), float("nan"), torch.float32),
        ((500, 2000), -1, torch.int64),
        ((500, 4000), False, torch.bool),
        ((200, 3000), -1, torch.int8),
    ],
)
def test_full_equals_torch_full(shape, fill, dtype):
    got = huge_pages.full(shape, fill, dtype, "cpu")
    expected = torch.full(shape, fill, dtype=dtype)
    assert got.shape == expected.shape and got.dtype == expected.dtype and got.is_contiguous()
    torch.testing.assert_close(got, expected, rtol=0, atol=0, equal_nan=True)


def test_advise_needs_a_whole_huge_page():
    assert not huge_pages.advise(huge_pages.HUGE_PAGE + 1, huge_pages.HUGE_PAGE)  # no whole huge page inside


@pytest.mark.skipif(not hasattr(mmap, "MADV_HUGEPAGE"), reason="no MADV_HUGEPAGE on this system")
def test_only_large_tensors_ask_for_huge_pages_over_their_own_whole_pages(monkeypatch):
    calls = []

    def madvise(start: int, length: int, advice: int) -> int:
        calls.append((start, length, advice))
        return 0

    monkeypatch.setattr(huge_pages, "_MADVISE", madvise)
    huge_pages.full((1000, 1000), 0.0, torch.float32, "cpu")  # 4 MB: it may sit in the heap
    assert calls == []
    big = huge_pages.full((9, 1024, 1024), 1.0, torch.float32, "cpu")  # 36 MiB
    nbytes = big.numel() * big.element_size()
    ((start, length, advice),) = calls
    assert start % huge_pages.HUGE_PAGE == 0 and length % huge_pages.HUGE_PAGE == 0
    assert big.data_ptr() <= start and start + length <= big.data_ptr() + nbytes
    assert length >= nbytes - 2 * huge_pages.HUGE_PAGE and advice == mmap.MADV_HUGEPAGE
    assert bool((big == 1.0).all())


@needs_thp
def test_large_buffers_are_eligible_for_huge_pages():
    """The memories' buffers and the records' columns are asked for huge pages; with THP set to ``madvise`` a plain
    torch.full of the same size is not eligible, so the check can tell."""
    memory = SampleMemory.empty(500, 4000, torch.float32, "cpu")  # over 32 MB each: mapped afresh by malloc
    column = Stored.REAL.empty((500, 4000, 6), torch.float32, "cpu")
    for tensor in (memory.motor, memory.hand, memory.stick, column):
        assert _eligible(tensor)
    if _thp_mode() == "madvise":
        assert not _eligible(torch.full((500, 6, 4000), 0.0))
