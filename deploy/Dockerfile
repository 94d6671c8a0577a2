# syntax=docker/dockerfile:1
# cosma serve in a container. Build from the repository root (the context
# must hold Cargo.toml; .dockerignore keeps it to what the build needs):
#
#   docker build -f deploy/Dockerfile -t cosma .
#   docker run -d --name cosma -p 8080:8080 \
#       -v /srv/solver-output:/data:ro -v cosma-store:/var/lib/cosma \
#       -e COSMA_TOKEN=... --stop-timeout 300 cosma
#
# The configuration is deploy/container.toml, at /etc/cosma/cosma.toml
# (listens on 0.0.0.0:8080, watches /data, stores in /var/lib/cosma/store);
# mount another file there to change it. See deploy/README.md.

# --- build -------------------------------------------------------------------
# The toolchain this repository is built and tested with (Cargo.toml asks
# for rust-version 1.85 at least). Bookworm, like the runtime image, so the
# binary's glibc requirement matches.
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
# The registry and target directories are build caches, not layers: a
# rebuild after a source change compiles cosma only. The binary is copied
# out of the cache mount, without its debug info (the release profile keeps
# line tables for profiling; they are most of its size).
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin cosma \
    && strip --strip-debug -o /usr/local/bin/cosma target/release/cosma

# --- runtime -----------------------------------------------------------------
FROM debian:bookworm-slim
# A fixed UID, so a bind-mounted store can be chowned to it on the host
# (chown -R 10001:10001 DIR). The solver output only needs to be readable.
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/cosma --no-create-home \
        --shell /usr/sbin/nologin cosma \
    && mkdir -p /var/lib/cosma /data /etc/cosma \
    && chown cosma:cosma /var/lib/cosma
COPY --from=build /usr/local/bin/cosma /usr/local/bin/cosma
# The documented defaults, for reference (cosma has them built in).
COPY config/default.toml /usr/local/share/cosma/config/default.toml
COPY models/ /usr/local/share/cosma/models/
COPY deploy/container.toml /etc/cosma/cosma.toml

USER cosma:cosma
WORKDIR /var/lib/cosma
ENV RUST_LOG=info NO_COLOR=1
# The store (keep it: latents, analyses, alerts) and the watched solver
# output (read only).
VOLUME ["/var/lib/cosma", "/data"]
EXPOSE 8080

# SIGTERM stops cleanly (the timesteps in flight are flushed, the analyses
# of complete runs finished); give it time with --stop-timeout /
# stop_grace_period, the default 10 s may cut it short. A SIGKILL after that
# loses nothing: the next start stores what was missing.
STOPSIGNAL SIGTERM
# /health answers without a token; `cosma query` reaches 0.0.0.0 on
# loopback, exits non-zero when the daemon does not answer. No shell.
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD ["/usr/local/bin/cosma", "query", "--config", "/etc/cosma/cosma.toml", "--timeout", "5", "health"]
ENTRYPOINT ["/usr/local/bin/cosma"]
CMD ["serve", "--config", "/etc/cosma/cosma.toml"]
