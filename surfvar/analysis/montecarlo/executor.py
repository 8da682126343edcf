"""Where blocks of trials run: in this process, on a local process pool (fork on Linux) or on
Dask workers; and the task every worker runs (build the model once, sample, trace). The result
of a block does not depend on where it ran (docs/montecarlo.md, "Execution and
reproducibility").
"""
from __future__ import annotations

import hashlib
import json
import os
from typing import Callable, Sequence

import numpy as np

from ...errors import InputError
from .blas import OneBlasThread
from .blocktrace import trace_trials
from .constants import BLOCK, REFERENCES
from .context import RayContext
from .kernels import quad, slope
from .overlay import OverlayModel, envelope_model, traditional_model
from .sampler import sample_envelope, traditional_shapes
from .stats import worst_field


_MODELS: dict = {}
_WORKER_CTX: RayContext | None = None


def spec_key(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:20]


def model_for(ctx: RayContext, spec: dict) -> OverlayModel:
    key = (ctx.key, spec["key"])
    model = _MODELS.get(key)
    if model is None:
        if len(_MODELS) >= 8:
            _MODELS.clear()
        with OneBlasThread():
            if spec["kind"] == "envelope":
                from ..bands import Band

                b = spec["band"]
                model = envelope_model(ctx, spec["upper"], spec["lower"], Band.from_dict(b),
                                       spec["key"])
            elif spec["kind"] == "band":
                from .band import band_model

                model = band_model(ctx, spec)
            else:
                model = traditional_model(ctx, tuple(spec["terms"]))
        _MODELS[key] = model
    return model


def _run_blocks(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    with OneBlasThread():
        return _run_blocks_1(ctx, spec, blocks, params)


def _run_blocks_1(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    model = model_for(ctx, spec)
    if spec["kind"] == "band":
        return _run_band_blocks(ctx, model, spec, blocks, params)
    out = []
    for b in blocks:
        if spec["kind"] == "envelope":
            A = sample_envelope(model, params["seed"], spec["tag"], int(b), params["steps"])
        else:
            A = traditional_shapes(model, params["seed"], int(b)) * params["sigma_mm"]
        tr = trace_trials(ctx, model, A)
        out.append({
            "block": int(b), "pv": tr.pv[params["reference"]], "lost": tr.lost,
            "worst_by": {name: worst_field(tr.pv[name]) for name in REFERENCES},
            "sag_rms_um": np.sqrt(np.maximum(quad(A, model.Q), 0.0)) * 1e3,
            "slope_urad": slope(model.G, A) * 1e6,
            "model_sag_error": tr.model_sag_error, "model_slope_error": tr.model_slope_error,
            "exact": tr.exact,
        })
    return out


def _run_band_blocks(ctx: RayContext, model: OverlayModel, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    """Blocks of the band sampler: draw, check against the envelope, trace every drawn trial
    (:func:`.evaluate.evaluate_block`); with ``spec["errors"]`` (``--sampler worst``) the blocks
    are groups of :data:`BLOCK` of those coefficient vectors instead, exact in every field."""
    from .band import sample_band
    from .evaluate import evaluate_block

    out = []
    for b in blocks:
        if spec.get("errors") is not None:
            A = np.asarray(spec["errors"], float)[int(b) * BLOCK:(int(b) + 1) * BLOCK]
            ev = evaluate_block(ctx, model, A, params["threshold"], exact_fields="all")
            acc, scale = ev.accepted, np.full(A.shape[0], np.nan)
        else:
            A, acc, scale = sample_band(model, params["seed"], spec["tag"], int(b))
            ev = evaluate_block(ctx, model, A, params["threshold"], acc)
        out.append({
            "block": int(b), "pv": ev.pv, "accepted": acc, "scale": scale, "lost": ev.lost,
            "worst_by": ev.worst_by, "sag_rms_um": ev.sag_rms_um, "slope_urad": ev.slope_urad,
            "model_sag_error": ev.model_sag_error, "model_slope_error": ev.model_slope_error,
            "exact": ev.exact_retrace, "exact_tilt_lps": ev.exact_tilt,
        })
    return out


def _pool_init(ctx: RayContext) -> None:
    import signal

    global _WORKER_CTX
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and ends the workers
    _WORKER_CTX = ctx


def _pool_task(spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    return _run_blocks(_WORKER_CTX, spec, blocks, params)


def _dask_task(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    return _run_blocks(ctx, spec, blocks, params)


class Runner:
    """Runs lists of blocks: in this process, on a local process pool, or on Dask."""

    def __init__(self, ctx: RayContext, jobs: int | None = None, scheduler: str | None = None):
        self.ctx = ctx
        self.jobs = max(1, int(jobs if jobs is not None else (os.cpu_count() or 1)))
        self.scheduler = scheduler
        self.pool = None
        self.client = None
        self.cluster = None
        self.ctx_future = None
        if scheduler:
            self._start_dask(scheduler)
            self.kind = "dask"
        elif self.jobs > 1:
            self.kind = "processes"
        else:
            self.kind = "serial"

    def describe(self) -> str:
        if self.kind == "dask":
            return f"dask ({'LocalCluster' if self.scheduler == 'local' else self.scheduler}, {self.workers} workers)"
        if self.kind == "processes":
            return f"{self.jobs} local processes"
        return "this process"

    @property
    def workers(self) -> int:
        if self.kind == "dask":
            try:
                return max(1, len(self.client.scheduler_info().get("workers", {})))
            except Exception:  # pragma: no cover - informational only
                return self.jobs
        return self.jobs if self.kind == "processes" else 1

    def _start_dask(self, scheduler: str) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler needs Dask: install the optional extra with "
                             "`pip install surfvar[distributed]` (or `pip install \"dask[distributed]\"`)") from None
        if scheduler == "local":
            try:
                self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True,
                                            dashboard_address=None)
            except RuntimeError as exc:
                raise InputError(f"could not start a Dask LocalCluster ({exc}); Dask starts its workers by "
                                 "spawning, so a script must call montecarlo under `if __name__ == '__main__':`") from None
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
        self.ctx_future = self.client.scatter(self.ctx, broadcast=True)

    def _ensure_pool(self):
        if self.pool is None:
            import multiprocessing
            import sys
            from concurrent.futures import ProcessPoolExecutor

            # Linux: fork (fast, and works from a script without a __main__ guard, which the spawn
            # and forkserver methods would re-import); elsewhere the platform's default (spawn)
            method = "fork" if sys.platform.startswith("linux") else None
            saved = {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
            for v in saved:      # spawned workers: one BLAS thread each (the workers are the parallelism)
                os.environ[v] = "1"
            try:
                self.pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=multiprocessing.get_context(method),
                                                initializer=_pool_init, initargs=(self.ctx,))
                list(self.pool.map(_noop, range(self.jobs)))   # start the workers now
            finally:
                for v, old in saved.items():
                    if old is None:
                        os.environ.pop(v, None)
                    else:
                        os.environ[v] = old
        return self.pool

    def _chunks(self, blocks: list[int]) -> list[list[int]]:
        n = len(blocks)
        if self.kind == "serial":
            size = 1
        else:
            size = max(1, min(4, n // (self.workers * 6)))
        return [blocks[i:i + size] for i in range(0, n, size)]

    def run(self, spec: dict, blocks: Sequence[int], params: dict, on_result: Callable[[dict], None]) -> None:
        """Compute ``blocks``; ``on_result`` is called with each finished block's result (in the
        calling thread). On Ctrl-C the pending work is cancelled and KeyboardInterrupt re-raised
        after every finished result was delivered."""
        blocks = [int(b) for b in blocks]
        if not blocks:
            return
        chunks = self._chunks(blocks)
        if self.kind == "serial":
            for ch in chunks:
                for r in _run_blocks(self.ctx, spec, ch, params):
                    on_result(r)
            return
        if self.kind == "processes":
            from concurrent.futures import FIRST_COMPLETED, wait

            pool = self._ensure_pool()
            futs = {pool.submit(_pool_task, spec, ch, params) for ch in chunks}
            try:
                while futs:
                    done, futs = wait(futs, return_when=FIRST_COMPLETED)
                    for f in done:
                        for r in f.result():
                            on_result(r)
            except KeyboardInterrupt:
                self._harvest(futs, on_result)
                self._kill_pool()
                raise
            return
        from dask.distributed import as_completed

        futs = [self.client.submit(_dask_task, self.ctx_future, spec, ch, params, pure=False) for ch in chunks]
        delivered = set()
        try:
            for f in as_completed(futs):
                res = f.result()
                delivered.add(f.key)
                for r in res:
                    on_result(r)
        except KeyboardInterrupt:
            for f in futs:
                if f.key not in delivered and f.status == "finished":
                    delivered.add(f.key)
                    for r in f.result():
                        on_result(r)
            self.client.cancel([f for f in futs if f.key not in delivered])
            raise

    @staticmethod
    def _harvest(futs, on_result) -> None:
        for f in list(futs):
            if f.done() and not f.cancelled() and f.exception() is None:
                for r in f.result():
                    on_result(r)
            else:
                f.cancel()

    def _kill_pool(self) -> None:
        pool, self.pool = self.pool, None
        if pool is None:
            return
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:          # the workers this runner started, by their handles
            if p.is_alive():
                p.terminate()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        if self.client is not None:
            try:
                self.client.close()
            finally:
                self.client = None
        if self.cluster is not None:
            try:
                self.cluster.close()
            finally:
                self.cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _noop(_):
    return None


def report_progress(progress, label: str, done: int, total: int) -> None:
    if progress is not None:
        progress(label, done, total)
