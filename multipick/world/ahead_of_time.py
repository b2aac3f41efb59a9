"""A function of row tensors compiled ahead of time into one C++ kernel, kept on disk.

``torch.compile`` checks its guards and runs its wrappers at every call: the contact test of two
moves took ~0.4 ms a call that way, most of it around the kernel, and needed its inputs marked
dynamic at every call. :class:`AheadOfTimeKernel` exports the function once with
:func:`torch.export.export` (the number of rows left dynamic), compiles the exported program with
AOTInductor, and calls the loaded kernel directly: ~0.08 ms for the same two moves on two CPU
cores. Compiling takes about a minute on two cores, so the compiled package is kept in
a cache folder under a key made of the exported program itself (its code and its constant
tensors) and of the torch version: a changed function, other fixed settings or another torch
compile again, never reuse a kernel that computes something else.
"""

from __future__ import annotations

import hashlib
import os
import platform
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

# Environment variable that moves the cache folder (default: the user's cache folder).
CACHE_VARIABLE = "MULTIPICK_CACHE"


def cache_folder() -> Path:
    """Where compiled kernels are kept: ``$MULTIPICK_CACHE``, else ``$XDG_CACHE_HOME/multipick``,
    else ``~/.cache/multipick``; a ``kernels`` folder inside it."""
    root = os.environ.get(CACHE_VARIABLE) or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "multipick"
    return Path(root) / "kernels"


class _RowFunction(torch.nn.Module):
    """``function`` as the module that :func:`torch.export.export` traces."""

    def __init__(self, function: Callable[..., torch.Tensor]):
        super().__init__()
        self.function = function

    def forward(self, *rows: torch.Tensor) -> torch.Tensor:
        return self.function(*rows)


class AheadOfTimeKernel:
    """``function(*rows)`` compiled ahead of time for any number of rows (two at least).

    Args:
        function: A pure function of tensors that share their first dimension (the rows), returning
            one tensor; everything else it reads is fixed into the kernel.
        example_rows: Inputs to trace it with, two rows or more; their other dimensions, dtypes and
            device are fixed into the kernel.
        name: A short name for the cached file.

    Attributes:
        seconds: Wall time of exporting and of compiling or loading the kernel.
        cached: Whether the kernel came from the cache folder.
    """

    def __init__(self, function: Callable[..., torch.Tensor], example_rows: tuple[torch.Tensor, ...], name: str):
        tic = time.perf_counter()
        rows = tuple(row.detach().clone() for row in example_rows)  # outside inference mode, as export needs
        moves = torch.export.Dim("rows", min=2)
        with warnings.catch_warnings():  # export warns about its own internals, not about the function
            warnings.simplefilter("ignore")
            program = torch.export.export(_RowFunction(function), rows, dynamic_shapes=(tuple({0: moves} for _ in rows),))
        path = cache_folder() / f"{name}-{_program_key(program)}.pt2"
        self.cached = path.is_file()
        if not self.cached:
            _compile_into(program, path)
        package = torch._inductor.aoti_load_package(str(path))
        # The package's own call parses its input and output structure at every call (~0.2 ms);
        # the inputs are a flat list of tensors and the output one tensor, so run it directly
        loader = getattr(package, "loader", None)
        self._run = (lambda rows: loader.boxed_run(list(rows))[0]) if loader is not None else (lambda rows: package(*rows))
        self.seconds = time.perf_counter() - tic

    def __call__(self, *rows: torch.Tensor) -> torch.Tensor:
        """The function's value for ``rows`` (two rows or more, shaped as the example rows)."""
        return self._run(rows)


# ------------------------------------------------------------------ the cache
def _program_key(program: torch.export.ExportedProgram) -> str:
    """A digest of what the kernel computes: the program's code, its constant tensors, the torch
    version and the machine's architecture."""
    digest = hashlib.sha256()
    for part in (torch.__version__, platform.machine(), program.graph_module.code, str(program.range_constraints)):
        digest.update(part.encode())
    for name, value in sorted({**program.constants, **program.state_dict}.items()):
        tensor = value.detach().cpu().contiguous()
        digest.update(f"{name}{tuple(tensor.shape)}{tensor.dtype}{value.device.type}".encode())
        digest.update(tensor.view(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()[:24]


def _compile_into(program: torch.export.ExportedProgram, path: Path) -> None:
    """Compiles ``program`` with AOTInductor into the package ``path``, written whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(suffix=".pt2", dir=path.parent)
    os.close(handle)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch._inductor.aoti_compile_and_package(program, package_path=partial)
        os.replace(partial, path)  # another process compiling the same kernel writes the same package
    finally:
        if os.path.exists(partial):
            os.remove(partial)
