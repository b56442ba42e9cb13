"""Every spatial kernel's disk cache is checked against the whole package's source, not its own file's."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import progvlm.edge.spatial as spatial
from numba.core.registry import CPUDispatcher
from progvlm.edge.spatial import jit


def test_package_digest_follows_any_module_of_the_package(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("X = 1\n")
    (tmp_path / "b.py").write_text("Y = 2\n")
    (tmp_path / "notes.txt").write_text("not a module\n")
    first = jit.package_digest(tmp_path)
    (tmp_path / "notes.txt").write_text("edited\n")
    assert jit.package_digest(tmp_path) == first
    (tmp_path / "b.py").write_text("Y = 3\n")  # a constant a kernel in a.py might have frozen
    assert jit.package_digest(tmp_path) != first
    (tmp_path / "b.py").write_text("Y = 2\n")
    assert jit.package_digest(tmp_path) == first


def test_every_kernel_is_stamped_with_the_package_digest() -> None:
    kernels = []
    for info in pkgutil.iter_modules(spatial.__path__):
        module = importlib.import_module(f"{spatial.__name__}.{info.name}")
        kernels += [obj for obj in vars(module).values()
                    if isinstance(obj, CPUDispatcher) and obj.__module__ == module.__name__]
    assert len(kernels) >= 10
    digest = jit.package_digest()
    for kernel in kernels:
        locator = kernel._cache._impl._locator  # numba's internals: if they move, check the cache by hand
        assert isinstance(locator, jit._PackageStamp), kernel
        assert locator.get_source_stamp() == digest
