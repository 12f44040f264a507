"""Render state batches on several CPU cores: the calling process plus worker processes.

Imitation training on a CPU spends about half its time rendering (the round-0 aggregate, every DAgger rollout
step). :class:`RenderWorkers` keeps ``workers`` worker processes (forked on Linux, as torch's DataLoader workers;
spawned elsewhere), each with its own copy of the generator (taken once, when they start), and renders every batch in ``workers + 1`` contiguous parts: the first in the calling
process, the others in the workers at the same time. Each sample's image depends only on its state, so the result
is the image of a single-process render up to the floating-point effects of a smaller batch (none for the core's
analytic ``TinyGenerator``; below float16 resolution for the voxel generator, whose images the aggregate stores
as float16).

Convention: inputs are (N, 6 + D) float32 CPU state vectors (:meth:`navpose_core.state.NavState.as_vector`);
outputs (N, 3, S, S) float32 CPU images in [-1, 1], in input order. Workers render with one torch thread and
gradients off; while they render, the calling process renders its part with one thread too and then returns to its
own thread count (so a training process may run its network with ``torch.set_num_threads(1 + workers)`` between
render calls: the two-core path of ``benchmarks/dagger_throughput.py``). CPU only: a generator on a GPU renders in the calling process (pass ``workers=0``).
"""

from __future__ import annotations

import multiprocessing.connection
from typing import Any

import torch
import torch.multiprocessing as mp
from torch import Tensor

from navpose_core.errors import ConfigError, InvalidInputError
from navpose_core.protocols import Generator
from navpose_core.state import NavState

START_TIMEOUT_S = 300.0
"""How long a worker may take to start (import torch and the generator's plugin, receive the generator)."""


@torch.no_grad()
def render_vectors(generator: Generator, vectors: Tensor) -> Tensor:
    """The generator's images of (N, 6 + D) state vectors, gradients off, checked finite."""
    image = generator.render(NavState.from_vector(vectors))
    if not bool(torch.isfinite(image).all()):
        raise InvalidInputError(
            f"generator {type(generator).__name__} rendered NaN/inf; check its checkpoint and the state"
        )
    return image


def _serve(generator: Generator, conn: multiprocessing.connection.Connection) -> None:
    """Worker loop: receive state vectors, send back their images (or the error's text); None stops it."""
    torch.set_num_threads(1)
    conn.send(("ready", None))
    while True:
        vectors = conn.recv()
        if vectors is None:
            break
        try:
            conn.send(("ok", render_vectors(generator, vectors).float().contiguous()))
        except Exception as exc:  # noqa: BLE001 - the parent re-raises it, one line
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    conn.close()


class RenderWorkers:
    """The calling process and ``workers`` worker processes rendering parts of every batch at the same time.

    Use as a context manager or call :meth:`close`; the workers are daemons (they end with the parent).
    """

    def __init__(self, generator: Generator, workers: int = 1) -> None:
        if workers < 0:
            raise ConfigError(f"render_workers must be >= 0, got {workers}")
        self.generator = generator
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        if workers == 0:
            return
        # fork where the platform has it (as torch's DataLoader workers: no re-import of the caller's script, the
        # generator inherited as it is); spawn elsewhere (the generator is pickled to the workers)
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        try:
            for _ in range(workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(generator, child), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            for conn in self._conns:
                self._receive(conn, START_TIMEOUT_S)
        except BaseException:
            self.close()
            raise

    @property
    def workers(self) -> int:
        return len(self._procs)

    def _receive(self, conn: Any, timeout: float | None = None) -> Any:
        if timeout is not None and not conn.poll(timeout):
            raise InvalidInputError(f"a render worker did not start within {timeout:.0f} s; "
                                    "run with render_workers=0 (render in this process)")
        try:
            status, payload = conn.recv()
        except EOFError as exc:
            raise InvalidInputError("a render worker died (out of memory, or killed); "
                                    "run with render_workers=0 (render in this process)") from exc
        if status == "error":
            raise InvalidInputError(f"a render worker failed: {payload}")
        return payload

    def render(self, vectors: Tensor) -> Tensor:
        """Images (N, 3, S, S) float32 of ``vectors`` (N, 6 + D), rendered in parts on every process."""
        vectors = vectors.detach().to("cpu", torch.float32).contiguous()
        n = int(vectors.shape[0])
        if not self._conns or n < 2:
            return render_vectors(self.generator, vectors).float()
        parts = list(torch.tensor_split(vectors, min(n, len(self._conns) + 1)))
        busy = []
        for conn, part in zip(self._conns, parts[1:]):
            conn.send(part.clone())
            busy.append(conn)
        # the workers render on the other cores: this process renders its part with one thread (a training process
        # that runs its network with several intra-op threads would otherwise oversubscribe the cores)
        threads = torch.get_num_threads()
        if threads > 1:
            torch.set_num_threads(1)
        try:
            images = [render_vectors(self.generator, parts[0]).float()]
        finally:
            if threads > 1:
                torch.set_num_threads(threads)
        images += [self._receive(conn) for conn in busy]
        return torch.cat(images)

    def close(self) -> None:
        """Stop and join the workers (idempotent)."""
        for conn in self._conns:
            try:
                conn.send(None)
                conn.close()
            except (OSError, BrokenPipeError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        self._conns, self._procs = [], []

    def __enter__(self) -> RenderWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
