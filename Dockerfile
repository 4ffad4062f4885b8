# One image for every fdo process: plan job, router, agents, plant, recorder (docs/deploy.md).
#   docker build -t fdo:0.1.0 .        docker run --rm fdo:0.1.0 --help
# Two stages: the build stage's pip caches and build isolation never reach the final image.
FROM python:3.11-slim-bookworm AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY topology topology
COPY plant plant
COPY netem netem
COPY agent agent
COPY swarm swarm
# No dev extras. pip and setuptools are not needed at run time, nor are the test suites
# that numpy, scipy and others ship (about 55 MB together).
RUN python -m venv /opt/fdo \
 && /opt/fdo/bin/pip install --no-cache-dir . \
 && /opt/fdo/bin/pip uninstall --yes pip setuptools \
 && find /opt/fdo/lib -depth -type d \( -name tests -o -name test \) -exec rm -rf {} +

FROM python:3.11-slim-bookworm
COPY --from=build /opt/fdo /opt/fdo
COPY examples /opt/fdo/examples
# /run/fdo is where compose mounts the run volume: a fresh named volume takes this owner.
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
    OMP_NUM_THREADS=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib
EXPOSE 7447
ENTRYPOINT ["fdo"]
CMD ["--help"]
