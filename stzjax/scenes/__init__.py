"""Scenes: one module per figure of the paper. Each has `compute(...)` -> arrays and
`plot(result) -> matplotlib Figure`; `render(out_path, ...)` writes the PNG."""
