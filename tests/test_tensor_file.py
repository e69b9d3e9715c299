"""tensor_file.write: the bytes safetensors writes, from tensors of any layout, without a second copy in memory."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import textwrap

import pytest
import torch
from safetensors.torch import load_file, save

from torchtool import tensor_file


def _mixed() -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    buffer = torch.randn(5, 3, 40, generator=generator, dtype=torch.float64)
    return {
        "state.memory.points": buffer[..., :17],  # a trimmed buffer: not contiguous
        "record.choice": torch.randint(-1, 4, (6, 9), generator=generator, dtype=torch.int8)[:, :5],
        "count": torch.tensor([3, 0, 17], dtype=torch.int64),
        "scale": torch.tensor(2.5, dtype=torch.float32),  # 0-d
        "empty": torch.zeros(4, 0, dtype=torch.float32),
        "flags": torch.tensor([True, False, True]),
        "half": torch.randn(7, generator=generator).to(torch.bfloat16),
        "a": torch.arange(12, dtype=torch.int32).reshape(3, 4).t(),  # transposed
        "z": torch.randn(3, 2, generator=generator).to(torch.float16),
        "u": torch.arange(5, dtype=torch.uint8),
        'één 日本 "quoted" \\ \t': torch.arange(3, dtype=torch.int16),  # the header is UTF-8, not escaped ASCII
        "one of a column": torch.randn(1, 4, generator=generator)[:, 0],  # one element, stride 4: "contiguous"
        "one of a matrix": torch.randn(4, 4, generator=generator)[1:2, 2:3],
    }


def test_the_file_is_the_bytes_safetensors_writes(tmp_path):
    tensors = _mixed()
    digest = tensor_file.write(tensors, tmp_path / "t.safetensors")
    expected = save({name: value.contiguous() for name, value in tensors.items()})
    assert (tmp_path / "t.safetensors").read_bytes() == expected
    assert digest == hashlib.sha256(expected).hexdigest()


def test_slabs_of_one_row_and_of_many_rows_give_the_same_file(tmp_path, monkeypatch):
    tensors = {"big": torch.randn(9, 4, 50, dtype=torch.float64)[:, :, 3:41], "rows": torch.randn(100, 3)[::2]}
    expected = save({name: value.contiguous() for name, value in tensors.items()})
    for slab in (1, 8 * 4 * 38 * 2 + 5, 1 << 30):
        monkeypatch.setattr(tensor_file, "SLAB_BYTES", slab)
        tensor_file.write(tensors, tmp_path / f"{slab}.safetensors")
        assert (tmp_path / f"{slab}.safetensors").read_bytes() == expected


def test_safetensors_reads_it_back(tmp_path):
    tensors = _mixed()
    tensor_file.write(tensors, tmp_path / "t.safetensors")
    loaded = load_file(tmp_path / "t.safetensors")
    assert sorted(loaded) == sorted(tensors)
    for name, value in tensors.items():
        assert loaded[name].dtype == value.dtype and torch.equal(loaded[name], value), name


def test_bad_tensors_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"huge has dtype torch\.complex64; allowed: uint64, int64"):
        tensor_file.write({"huge": torch.zeros(2, dtype=torch.complex64)}, tmp_path / "t")
    with pytest.raises(TypeError, match="x is a list, expected a tensor"):
        tensor_file.write({"x": [1.0]}, tmp_path / "t")
    with pytest.raises(ValueError, match="names as strings other than '__metadata__'"):
        tensor_file.write({"__metadata__": torch.zeros(1)}, tmp_path / "t")
    with pytest.raises(ValueError, match="has no UTF-8 form"):
        tensor_file.write({"a\ud800": torch.zeros(1)}, tmp_path / "t")
    with pytest.raises(ValueError, match=r"sparse is torch\.sparse_coo, expected a dense"):
        tensor_file.write({"sparse": torch.eye(3).to_sparse()}, tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_writing_a_trimmed_buffer_needs_no_copy_of_it(tmp_path):
    """A 400 MB view (the first 10/11 of a buffer's slots) is written with far less than its size in extra memory,
    also where one agent's row alone is larger than the scratch buffer."""
    script = textwrap.dedent(
        f"""
        import resource, torch
        from torchtool import tensor_file
        buffer = torch.ones(2, 500, 110_000, dtype=torch.float32)  # 440 MB, every page touched; rows of 200 MB
        view = buffer[..., :100_000]  # 400 MB, not contiguous
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tensor_file.write({{"buffer": view}}, {str(tmp_path / "t.safetensors")!r})
        print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)
        """
    )
    grown = int(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout)
    assert grown < 100, f"writing a 400 MB view grew the peak memory by {grown} MB"
