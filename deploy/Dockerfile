# The strata image for users with a registry: `deploy/build-images --mode dockerfile`, or
# `docker build -f deploy/Dockerfile -t strata:latest .` from the repository root. One image
# for every role; the command picks it (`up`, `train`, `run ...`, or the process binaries
# strata-coordinator, strata-learner, strata-actor as the entry point).
#
# Without a registry `deploy/build-images --mode offline` assembles the same layout FROM
# scratch from binaries built on the host: keep the two in step.
ARG RUST_IMAGE=rust:1.95-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS build
# actor/build.rs fetches the MuJoCo 3.17.0 library and the model files from PyPI with pip;
# iceoryx2 generates its POSIX bindings with bindgen, which loads libclang.
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-pip ca-certificates libclang-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release -j 2 -p strata \
    && mkdir -p /out/bin \
    && cp target/release/strata target/release/strata-coordinator \
        target/release/strata-learner target/release/strata-actor /out/bin/ \
    && cp -r .deps /out/deps

FROM ${RUNTIME_IMAGE}
# MuJoCo renders offscreen through EGL: Mesa's software device where there is no GPU.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri \
    && rm -rf /var/lib/apt/lists/*
RUN groupadd -g 10001 strata \
    && useradd -u 10001 -g 10001 -d /data -s /usr/sbin/nologin strata \
    && mkdir /data && chown strata:strata /data
COPY --from=build /out/bin/ /usr/local/bin/
COPY --from=build /out/deps/ /opt/strata/deps/
COPY configs/ /opt/strata/configs/
ENV STRATA_DEPS_DIR=/opt/strata/deps \
    LD_LIBRARY_PATH=/opt/strata/deps/mujoco-3.17.0/lib \
    HOME=/data
USER 10001:10001
WORKDIR /data
EXPOSE 50051
ENTRYPOINT ["/usr/local/bin/strata"]
CMD ["--help"]
