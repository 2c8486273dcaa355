"""Replaying a function as CUDA graphs (`CudaGraphed`), one captured graph per input shape.

At batch 1 a GPU waits on the CPU launching ~100 small kernels per denoising step; a replayed
graph launches them all at once.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


class CudaGraphed:
    """`fn(*inputs)` captured once per input shape and replayed: static input buffers are
    filled by copy, the captured output tensor is returned (cloned). CUDA only; unverified in
    this project's CI (no GPU), so any failure to capture falls back to calling `fn`."""

    def __init__(self, fn: Callable[..., torch.Tensor], warmup: int = 3):
        self.fn = fn
        self.warmup = warmup
        self.graphs: dict = {}
        self.failed = False

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        if self.failed:
            return self.fn(*inputs)
        key = tuple((tuple(t.shape), t.dtype) for t in inputs)
        entry = self.graphs.get(key)
        if entry is None:
            try:
                entry = self._capture(inputs)
            except RuntimeError:
                self.failed = True
                return self.fn(*inputs)
            self.graphs[key] = entry
        graph, static_in, static_out = entry
        for buf, t in zip(static_in, inputs, strict=True):
            buf.copy_(t)
        graph.replay()
        return static_out.clone()

    def _capture(self, inputs):
        static_in = [t.clone() for t in inputs]
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):
            for _ in range(self.warmup):
                self.fn(*static_in)
        torch.cuda.current_stream().wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            static_out = self.fn(*static_in)
        return graph, static_in, static_out
