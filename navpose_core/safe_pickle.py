"""A restricted unpickler for NOCS result and detection files.

NOCS ``results_*.pkl`` and Chen et al.'s ``nocs_det`` files are pickles of plain dicts of numpy
arrays. A pickle can name any importable callable and run it while loading, so these files are
read with an unpickler that resolves only the globals needed to rebuild numpy arrays, dtypes and
scalars, plus a few inert builtin containers. Anything else is refused *before* it is called.

Convention: python-2 pickles are decoded with ``encoding="latin1"`` (the numpy-safe choice; pure
ASCII strings read the same as with utf-8).
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

from navpose_core.errors import DatasetError, UnsafeFileError

#: (module, name) pairs the unpickler resolves; everything else raises UnsafeFileError.
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    {
        # numpy array / dtype / scalar reconstruction (numpy 1.x and 2.x module paths)
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        # protocol-2 pickles spell bytes as _codecs.encode(str, 'latin1')
        ("_codecs", "encode"),
        # inert containers
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "bytearray"),
        ("builtins", "complex"),
        ("builtins", "bytes"),
        ("collections", "OrderedDict"),
    }
)


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        # python-2 pickles spell builtins as __builtin__ (mapped back by pickle's fix_imports)
        if (module, name) in ALLOWED_GLOBALS or (module == "__builtin__" and ("builtins", name) in ALLOWED_GLOBALS):
            return super().find_class(module, name)
        raise UnsafeFileError(
            f"{self._source}: refused to unpickle global '{module}.{name}'; only numpy arrays and plain "
            "containers are allowed in NOCS result/detection files. Regenerate the file with plain dicts "
            "of numpy arrays (pickle.dump(dict_of_arrays, f)), or do not open files from untrusted sources."
        )


def safe_loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the restricted unpickler; ``source`` names it in errors."""
    if len(data) == 0:
        raise DatasetError(f"{source}: the file is empty (0 bytes); expected a pickled dict. Re-export it.")
    try:
        return _RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafeFileError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
            KeyError, UnicodeDecodeError, MemoryError, OverflowError, ImportError) as exc:
        raise DatasetError(
            f"{source}: not a readable pickle ({type(exc).__name__}: {exc}); the file is corrupt or "
            "truncated. Re-download or re-export it."
        ) from exc


def safe_load(path: str | os.PathLike[str]) -> Any:
    """Read and unpickle a file with :func:`safe_loads`; missing files raise DatasetError."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError as exc:
        raise DatasetError(f"{p}: file not found; check the path.") from exc
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read the file ({exc}).") from exc
    return safe_loads(data, str(p))
