# cotwin: the live digital twin: operator GUI, REST, WebSocket and the 3D view (/viewer/), all on
# port 8000 behind one access control; viser itself listens on 127.0.0.1 inside the container.
#   docker build -t cotwin .
#   docker run --rm -p 8000:8000 -v cotwin-runs:/data \
#     -e COTWIN_OPERATOR_TOKEN=... [-e COTWIN_VIEWER_TOKEN=...] cotwin
# Without COTWIN_OPERATOR_TOKEN a token is generated into /data/operator.token (0600; reused on
# the next start) and the GUI URL with it is printed in the log. Reached by another name or port
# than localhost:8000 (a LAN address, -p 9000:8000): -e COTWIN_ALLOWED_HOSTS=cell.lan:8000.
# Same install as `make install`: the package in editable mode (the MJCF models and the GUI are
# read from the source tree) and `npm ci` for the GUI's npm packages (uPlot), with Debian's
# nodejs/npm in a build stage only.

# ---- frontend packages (build stage; node is not in the final image)
FROM python:3.11-slim AS frontend
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends nodejs npm \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app/frontend
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error

# ---- runtime
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    COTWIN_DB=/data/cotwin.db

RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin cotwin \
    && mkdir -p /data && chown cotwin:cotwin /data

WORKDIR /app
# Dependencies first (cached while only the source changes): install the project's
# dependencies from pyproject.toml against empty package stubs, then the real tree.
COPY pyproject.toml ./
RUN mkdir -p sim server && touch sim/__init__.py server/__init__.py README.md \
    && pip install . && pip uninstall -y cotwin && rm -rf sim server build *.egg-info
COPY . .
RUN pip install --no-deps -e . && rm -rf build
# The compiled per-tick kernels (numba, sim/kernels), compiled once here into a cache the
# cotwin user owns, so that a container's first tick does not wait for the compiler.
ENV NUMBA_CACHE_DIR=/app/.numba-cache
RUN python -m sim.kernels.warm && chown -R cotwin:cotwin /app/.numba-cache
COPY --from=frontend /app/frontend/node_modules /app/frontend/node_modules

USER cotwin
# MuJoCo writes MUJOCO_LOG.TXT to the working directory: keep it (and the run store) in /data.
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=5s --start-period=40s --retries=3 \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)" || exit 1
# Only the app's port is bound to all interfaces; the 3D view (viser) binds 127.0.0.1:8080.
CMD ["cotwin", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080"]
