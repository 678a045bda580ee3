# One image for every cagetrack program (entrypoint: the `cagetrack` command).
#
#   docker build -f docker/Dockerfile -t cagetrack:local .            # official Python base
#   podman build -f docker/Dockerfile --build-arg BASE_IMAGE=cagetrack-base:local -t cagetrack:local .
#
# BASE_IMAGE needs python3 (>= 3.11) with venv; the default is the official slim image for
# machines with a registry. Without one, docker/build-base.sh makes a Debian base locally.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV VIRTUAL_ENV=/opt/cagetrack \
    PATH=/opt/cagetrack/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLBACKEND=Agg \
    HOME=/tmp

WORKDIR /src
# Dependencies first, exactly as pinned in pyproject.toml, in their own layer: a source
# change rebuilds only the small layer below.
COPY pyproject.toml ./
RUN python3 -m venv "$VIRTUAL_ENV" \
 && python3 -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
 && pip install -q -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

COPY README.md ./
COPY cagetrack ./cagetrack
COPY vehicle_agent ./vehicle_agent
COPY sim_bridge ./sim_bridge
COPY gcs ./gcs
# A regular (non-editable) install: the bundled scenarios and missions are package data
# (cagetrack/data/), so /src is not needed at run time. --no-deps: the layer above installed
# exactly the pinned dependencies. The smoke test runs outside /src, so it uses the install.
RUN pip install -q --no-deps . \
 && cd / && rm -rf /src \
 && cagetrack --help >/dev/null \
 && cagetrack scenarios >/dev/null \
 && cagetrack gcs mission sea-trial >/dev/null \
 && mkdir -p /results && chmod 1777 /results

WORKDIR /results
ENTRYPOINT ["cagetrack"]
CMD ["--help"]
