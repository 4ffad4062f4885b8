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

# Three stages: pip, its caches and the build never reach the final image, and the final
# image is one flattened root (see the `root` stage).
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
# Then fdo itself; out go pip and setuptools, which nothing runs, the test suites that numpy,
# scipy and others ship, headers, stubs and Cython sources, the scipy subpackages that no
# node imports (io, odr, cluster, datasets, fftpack, differentiate, misc: the nodes import
# scipy.linalg and scipy.signal, which pull in special, optimize, sparse, spatial, stats,
# interpolate, integrate, ndimage, fft) and numpy's C headers and static libraries (numpy.f2py
# stays: scipy's array-API layer does `from numpy import *`, which imports it). Bytecode is kept
# only for what a node imports (written by importing it once, as a node would): the rest of
# numpy's and scipy's would be 33 MB that no node reads, and compiles in memory should
# anything else import it. The same imports check that nothing a node needs was dropped; they
# run from / because /src/fdo, the sources, would shadow the installed package (which maps
# agent/, plant/, netem/ and topology/ into it).
# Extension modules come stripped from a host-made wheelhouse (fdo compose --wheels); where
# this stage has strip, they are stripped here. Never the libraries auditwheel vendored
# (*.libs/): strip breaks what patchelf rewrote (net/dockerrun.py, strip_wheel).
RUN set -eu; \
    if ls wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links wheels; fi; \
    /opt/fdo/bin/pip install --no-cache-dir --no-compile --no-deps "$@" .; \
    /opt/fdo/bin/pip uninstall --yes pip setuptools; \
    sp=$(echo /opt/fdo/lib/python3*/site-packages); \
    find /opt/fdo/lib -depth -type d \( -name tests -o -name test -o -name __pycache__ \) \
        -exec rm -rf {} +; \
    for d in io odr cluster datasets fftpack differentiate misc; do rm -rf "$sp/scipy/$d"; done; \
    rm -rf "$sp/numpy/_pyinstaller" "$sp/numpy/_core/include" "$sp/numpy/_core/lib" \
        "$sp/numpy/random/lib" /opt/fdo/bin/f2py /opt/fdo/bin/numpy-config; \
    find "$sp" \( -name '*.pyi' -o -name '*.pxd' -o -name '*.pyx' -o -name '*.h' -o -name '*.c' \
        -o -name '*.cpp' -o -name 'py.typed' \) -type f -delete; \
    if command -v strip >/dev/null; then find "$sp" -name '*.so*' -type f -not -path '*.libs/*' \
        -exec strip --strip-unneeded {} + 2>/dev/null || true; fi; \
    cd /; \
    /opt/fdo/bin/python -c "import fdo.cli.app, fdo.cli.nodes, fdo.net.nodes.agent, \
fdo.net.nodes.plant, fdo.net.nodes.recorder, fdo.agent.fixed_time, fdo.agent.kalman, \
fdo.agent.baselines.luenberger, fdo.agent.baselines.finite_time, fdo.study.outputs, fdo.net.prom, \
fdo.net.security"

# The run-time root: the base without what only installs or builds software (apt and dpkg,
# their state, caches and the libraries only they use, perl, docs, time zones, charset
# converters, venv's bundled wheels, the standard library's test modules, lib2to3, idlelib,
# ensurepip, distutils, pydoc data, sqlite3 and dbm), flattened into the final image below:
# deleting in a layer on top of the base would save nothing.
FROM ${BASE} AS root
RUN set -eu; \
    groupadd --gid 10001 fdo; \
    useradd --uid 10001 --gid 10001 --create-home fdo; \
    mkdir -p /run/fdo; \
    chown 10001:10001 /run/fdo; \
    rm -rf /var/lib/apt/lists/* /var/cache/* /var/log/* /usr/share/doc /usr/share/man \
        /usr/share/info /usr/share/locale /usr/share/python-wheels /usr/share/perl* \
        /usr/lib/x86_64-linux-gnu/gconv /usr/lib/x86_64-linux-gnu/perl* /usr/bin/perl* \
        /usr/share/zoneinfo /var/lib/dpkg/info /usr/bin/apt* /usr/bin/dpkg* /usr/lib/apt \
        /usr/lib/dpkg /etc/apt; \
    cd /usr/lib/x86_64-linux-gnu; \
    rm -f libapt-* libgnutls* libp11-kit* libunistring* libidn2* libtasn1* libnettle* \
        libhogweed* libdb-5* libsqlite3*; \
    for lib in /usr/lib/python3.* /usr/local/lib/python3.*; do \
        [ -d "$lib" ] || continue; \
        rm -rf "$lib/test" "$lib/lib2to3" "$lib/idlelib" "$lib/ensurepip" "$lib/distutils" \
            "$lib/pydoc_data" "$lib/tkinter" "$lib/turtledemo" "$lib"/lib-dynload/_test* \
            "$lib"/lib-dynload/*_test* "$lib"/lib-dynload/xx* "$lib"/lib-dynload/_sqlite3* \
            "$lib"/lib-dynload/_dbm*; \
    done

FROM scratch
COPY --from=root / /
COPY --from=build /opt/fdo /opt/fdo
COPY examples /opt/fdo/examples
# What a node imports, on the trimmed root (writing no bytecode: this layer stays empty).
RUN PYTHONDONTWRITEBYTECODE=1 /opt/fdo/bin/python -c "import fdo.cli.app, fdo.net.nodes.agent, \
fdo.net.nodes.plant, fdo.net.nodes.recorder, fdo.agent.baselines.luenberger, fdo.net.security"
# Numeric, so that a runtime can check it is not root (e.g. Kubernetes runAsNonRoot).
# /run/fdo, where compose mounts the run volume, is its (a fresh named volume takes this owner).
USER 10001:10001
WORKDIR /home/fdo
# One BLAS thread, as the launcher gives its nodes: the same summation order, the same bits.
# (The base's own environment does not survive the flattening: PATH and LANG are set here.)
ENV PATH=/opt/fdo/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LANG=C.UTF-8 \
    PYTHONUNBUFFERED=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1
# 7447: the router's Zenoh port; 9464: each node's Prometheus metrics (--metrics-port).
EXPOSE 7447 9464
ENTRYPOINT ["fdo"]
CMD ["--help"]
