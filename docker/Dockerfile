# ClipFix cell: headless MuJoCo sim, estimator, supervisor, vision stub and the zenoh router.
#   docker build -f docker/Dockerfile -t clipfix .
#   docker run --rm clipfix                  # the whole cell in one container: clipfix-launch --secure
#   docker compose -f docker/compose.yaml up # one container per process (docker/compose.yaml)
FROM python:3.11-slim
WORKDIR /clipfix
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY sim sim
RUN pip install --no-cache-dir .
# Nothing runs as root. One folder per identity for its credentials (a volume each in
# compose.yaml): a named volume mounted there takes this owner and mode 0700.
RUN useradd --system --uid 10001 --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin clipfix \
 && install -d -o clipfix -g clipfix -m 0700 /run/clipfix \
 && for d in router sim estimator supervisor vision recorder view; do \
      install -d -o clipfix -g clipfix -m 0700 "/run/clipfix/$d"; \
    done
USER clipfix:clipfix
ENV PYTHONUNBUFFERED=1
CMD ["clipfix-launch", "--secure"]
