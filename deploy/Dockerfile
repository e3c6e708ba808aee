# One image for the Ray head and workers: the hcsp packages at /app, so that
# `ray job submit --working-dir .` and a plain `hcsp league run` both find them.
FROM python:3.11-slim
WORKDIR /app
# torch first, pinned to a CPU build (a bare `torch` pulls a multi-GB CUDA build)
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY sim sim
COPY workers workers
COPY league league
COPY api api
COPY presets presets
COPY checkpoints checkpoints
RUN pip install --no-cache-dir -e .
ENV RAY_USAGE_STATS_ENABLED=0
CMD ["hcsp", "--help"]
