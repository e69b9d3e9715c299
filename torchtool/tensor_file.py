"""A safetensors file written one slab of a tensor at a time, so that writing it needs no second copy in memory.

safetensors' own ``save_file`` takes every tensor contiguous and whole, so a checkpoint's trimmed buffers (the first
n of a memory's N slots: views that are not contiguous) and its phase-1 record so far had all to be copied before it
was called: a transient as large as the filled memories and the record, on top of them. :func:`write` writes the
bytes that ``safetensors.torch.save`` gives for the same tensors (header, order, padding: tested). A contiguous CPU
tensor is written from its own memory; any other is copied slab by slab (rows of its first dimension) into one
scratch buffer, so a write needs at most :data:`SLAB_BYTES` more. (Separate copies of each slab would not do:
the C allocator kept the freed slabs, 120 MB over a 400 MB tensor in 16 MB slabs, measured.) The bytes are hashed
as they are written. Reading stays safetensors' (``load_file``).

The format: a little-endian u64, the header's length; the header, JSON ``{name: {"dtype", "shape", "data_offsets":
[begin, end]}}`` padded with spaces to a multiple of 8 bytes; then the tensors' bytes, little-endian and row-major,
in the header's order: by dtype, in safetensors' order (by decreasing element size), then by name, so each tensor
starts aligned to its element size.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import sys

import torch

SLAB_BYTES = 1 << 24
"""The scratch buffer's size: the most bytes of a tensor copied at once."""

_DTYPES = {
    torch.uint64: "U64",
    torch.int64: "I64",
    torch.float64: "F64",
    torch.float32: "F32",
    torch.uint32: "U32",
    torch.int32: "I32",
    torch.bfloat16: "BF16",
    torch.float16: "F16",
    torch.uint16: "U16",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}
"""safetensors' names of the dtypes, in the order its files hold them (by decreasing element size)."""
_RANK = {dtype: rank for rank, dtype in enumerate(_DTYPES)}


def _header(tensors: dict[str, torch.Tensor]) -> tuple[bytes, list[str]]:
    """The header's bytes (its length, then the padded JSON) and the names in the order their bytes follow."""
    names = sorted(tensors, key=lambda name: (_RANK[tensors[name].dtype], name))
    header, offset = {}, 0
    for name in names:
        tensor = tensors[name]
        size = tensor.numel() * tensor.element_size()
        header[name] = {
            "dtype": _DTYPES[tensor.dtype],
            "shape": list(tensor.shape),
            "data_offsets": [offset, offset + size],
        }
        offset += size
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()  # UTF-8, as safetensors writes
    text += b" " * (-(len(text) + 8) % 8)
    return struct.pack("<Q", len(text)) + text, names


def _check(tensors: dict[str, torch.Tensor]) -> None:
    if sys.byteorder != "little":
        raise RuntimeError("tensor file: safetensors files are little-endian; this machine is not")
    for name, tensor in tensors.items():
        if not isinstance(name, str) or name == "__metadata__":
            raise ValueError(f"tensor file: expected tensor names as strings other than '__metadata__', got {name!r}")
        try:
            name.encode()
        except UnicodeEncodeError:
            raise ValueError(f"tensor file: the name {name!r} has no UTF-8 form (a lone surrogate)") from None
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"tensor file: {name} is a {type(tensor).__name__}, expected a tensor")
        if tensor.dtype not in _DTYPES:
            allowed = ", ".join(str(dtype).removeprefix("torch.") for dtype in _DTYPES)
            raise ValueError(f"tensor file: {name} has dtype {tensor.dtype}; allowed: {allowed}")
        if tensor.layout is not torch.strided:
            raise ValueError(f"tensor file: {name} is {tensor.layout}, expected a dense (strided) tensor")


def _in_place(tensor: torch.Tensor) -> bool:
    """Whether ``tensor``'s bytes are written from its own memory: contiguous on the CPU (else copied in slabs)."""
    return tensor.device.type == "cpu" and tensor.is_contiguous()


def _pieces(tensor: torch.Tensor, scratch: torch.Tensor):
    """The tensor's bytes, row-major, as CPU uint8 pieces.

    Its own memory where it is contiguous on the CPU; else slabs of rows of its first dimension copied in turn into
    ``scratch`` (uint8), and a row larger than ``scratch`` taken the same way, one dimension further in (a 1-D
    tensor's rows are single elements, so any tensor goes through any scratch of at least one element).
    """
    tensor = tensor.detach()
    if tensor.numel() == 0:
        return
    if _in_place(tensor):  # packed row-major from its offset, whatever its strides (a one-element view's)
        yield tensor.as_strided((tensor.numel(),), (1,)).view(torch.uint8)
        return
    if tensor.dim() == 0:
        tensor = tensor.reshape(1)
    row = tensor[0].numel() * tensor.element_size()
    if row > scratch.numel():  # more than one element (scratch holds one at least)
        for index in range(tensor.shape[0]):
            yield from _pieces(tensor[index], scratch)
        return
    step = scratch.numel() // row
    for start in range(0, tensor.shape[0], step):
        slab = tensor[start : start + step]
        nbytes = slab.numel() * slab.element_size()
        scratch[:nbytes].view(slab.dtype).view(slab.shape).copy_(slab)
        yield scratch[:nbytes]


def _scratch_bytes(tensors: dict[str, torch.Tensor]) -> int:
    """Bytes of the one buffer that every copied slab goes through.

    :data:`SLAB_BYTES`, or less where no tensor to copy needs as much, and at least one element of each.
    """
    copied = [t for t in tensors.values() if t.numel() and not _in_place(t)]
    return max((max(t.element_size(), min(SLAB_BYTES, t.numel() * t.element_size())) for t in copied), default=0)


def write(tensors: dict[str, torch.Tensor], path: str | os.PathLike) -> str:
    """Write ``tensors`` (any layout, any device) to a safetensors file at ``path``; returns its SHA-256 as hex.

    The file is written in place: a failed write leaves a partial file, which the caller removes (it makes the write
    atomic: ``files.write_atomic``, or a temporary folder as ``checkpoint.save``).

    Raises:
        ValueError: for a name that is not a string (or has no UTF-8 form), a dtype safetensors has no name for, or
            a sparse tensor.
        TypeError: for a value that is not a tensor.
        RuntimeError: on a big-endian machine.
    """
    _check(tensors)
    header, names = _header(tensors)
    digest = hashlib.sha256(header)
    scratch = torch.empty(_scratch_bytes(tensors), dtype=torch.uint8)  # one allocation: no heap of freed slabs
    with open(path, "wb") as handle:
        handle.write(header)
        for name in names:
            for piece in _pieces(tensors[name], scratch):
                data = memoryview(piece.numpy())
                digest.update(data)
                handle.write(data)
    return digest.hexdigest()
