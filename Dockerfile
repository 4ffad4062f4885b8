# One image for every fdo process: router, agents, plant, recorder (docs/deploy.md).
#
# Online (the base image and PyPI reachable):
#   docker build -t fdo:0.1.0 .
# Offline (no registry, no index): a local base and a wheelhouse made on the host, then
#   mmdebstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm - \
#     | docker import - fdo-base:bookworm
#   pip wheel . 'setuptools>=77' -w wheels/
#   docker build --network none --build-arg BASE=fdo-base:bookworm -t fdo:0.1.0 .
# or all of it in one command: fdo compose SCENARIO --run --base fdo-base:bookworm --wheels wheels/
#
# The base needs python3 (3.11, for the wheels) with its venv module; nothing else.
ARG BASE=python:3.11-slim-bookworm

# Two stages: pip, its caches and the build never reach the final image.
FROM ${BASE} AS build
WORKDIR /src
# The dependencies first, in a layer of their own: editing fdo's sources does not reinstall
# them. `wheel[s]` copies the wheelhouse when there is one and nothing when there is none
# (pyproject.toml comes along only so that the instruction always has a source).
COPY pyproject.toml wheel[s] /src/wheels/
# With a wheelhouse (wheels/*.whl, from `pip wheel . 'setuptools>=77'`) nothing is fetched
# (--no-index): the dependencies come from it, and so does the setuptools that builds fdo
# itself from these sources (never a stale fdo wheel that the wheelhouse may hold).
# No extras: matplotlib (fdo[figures]) is only needed where figures are drawn, and the
# recorder skips them with a note in metrics.json when it is absent.
RUN set -eu; \
    python3 -m venv /opt/fdo; \
    python3 -c "import tomllib; print(*tomllib.load(open('wheels/pyproject.toml', 'rb'))\
['project']['dependencies'], sep='\\n')" > /tmp/deps.txt; \
    if ls wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links wheels; fi; \
    /opt/fdo/bin/pip install --no-cache-dir --no-compile "$@" -r /tmp/deps.txt
COPY . .
# Then fdo itself; out go pip and setuptools, which nothing runs, and the test suites that
# numpy, scipy and others ship. Bytecode is kept only for what a node imports (written by
# importing it once, as a node would): the rest of numpy's and scipy's would be 33 MB that
# no node reads, and compiles in memory should anything else import it.
RUN set -eu; \
    if ls wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links wheels; fi; \
    /opt/fdo/bin/pip install --no-cache-dir --no-compile --no-deps "$@" .; \
    /opt/fdo/bin/pip uninstall --yes pip setuptools; \
    find /opt/fdo/lib -depth -type d \( -name tests -o -name test -o -name __pycache__ \) \
        -exec rm -rf {} +; \
    /opt/fdo/bin/python -c "import fdo.cli.app, fdo.cli.nodes, fdo.net.nodes.agent, \
fdo.net.nodes.plant, fdo.net.nodes.recorder, fdo.agent.fixed_time, fdo.agent.kalman, \
fdo.study.outputs, fdo.net.prom"

FROM ${BASE}
COPY --from=build /opt/fdo /opt/fdo
COPY examples /opt/fdo/examples
# /run/fdo is where compose mounts the run volume: a fresh named volume takes this owner.
# (groupadd/useradd are in every Debian base, minbase included.)
RUN groupadd --gid 10001 fdo \
 && useradd --uid 10001 --gid 10001 --create-home fdo \
 && mkdir -p /run/fdo \
 && chown 10001:10001 /run/fdo
# Numeric, so that a runtime can check it is not root (e.g. Kubernetes runAsNonRoot).
USER 10001:10001
WORKDIR /home/fdo
# One BLAS thread, as the launcher gives its nodes: the same summation order, the same bits.
ENV PATH=/opt/fdo/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1
# 7447: the router's Zenoh port; 9464: each node's Prometheus metrics (--metrics-port).
EXPOSE 7447 9464
ENTRYPOINT ["fdo"]
CMD ["--help"]
