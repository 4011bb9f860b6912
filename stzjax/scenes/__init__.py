"""Scenes: one module per figure of the paper. Each has `compute(...)` -> arrays and
`plot(result) -> matplotlib Figure`; `render(out_path, ...)` writes the PNG."""

#: The scene modules (import each by name: stzjax.scenes.softening, ...).
__all__ = ["compaction", "compaction_steps", "hysteresis", "resonance", "softening"]
