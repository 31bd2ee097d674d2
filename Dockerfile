# deeplo: `docker build -t deeplo .`, then run it on a folder of yours, mounted at /data (the working directory):
#   docker run --rm --user "$(id -u):$(id -g)" -v "$PWD:/data" deeplo ingest-kitti --root kitti/dataset --sequences 00 --out kitti.zarr
# Every default path (the catalog's stores, raw roots and sample data) lies under /data, so nothing is written
# inside the container; it runs as the unprivileged user `deeplo` (--user gives your own ids to the files it writes).
# CPU torch by default. For a CUDA build: docker build --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 -t deeplo:cuda .
FROM python:3.11-slim

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1 DEEPLO_CATALOG=/app/data_catalog.yaml \
    NUMBA_CACHE_DIR=/tmp/numba MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /app

RUN pip install --index-url "$TORCH_INDEX" "torch>=2.13,<2.14"
COPY pyproject.toml README.md data_catalog.yaml ./
COPY deeplo ./deeplo
COPY pipelines ./pipelines
RUN pip install . && pipe --help > /dev/null
# The image's catalog: the checkout's, its relative paths resolved against /data (the mounted folder) instead of /app.
RUN mkdir /data && cp data_catalog.yaml /data/ && \
    python -c "import sys, yaml; from pathlib import Path; from deeplo.io.catalog import load_catalog; \
Path(sys.argv[2]).write_text(yaml.safe_dump(load_catalog(Path(sys.argv[1])), sort_keys=False))" \
        /data/data_catalog.yaml /app/data_catalog.yaml && \
    rm /data/data_catalog.yaml && \
    useradd --create-home --uid 1000 deeplo && chown deeplo /data

USER deeplo
WORKDIR /data
# Warn (once, on stderr) when /data is no mount: what the container writes there is lost with it.
ENTRYPOINT ["sh", "-c", "grep -qs ' /data ' /proc/self/mountinfo || echo 'deeplo: /data is not a mounted folder: outputs are lost with the container (docker run -v \"$PWD:/data\" ...)' >&2; exec pipe \"$@\"", "pipe"]
CMD ["--help"]
