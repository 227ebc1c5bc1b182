# ClipFix cell: headless MuJoCo sim, estimator and supervisor processes.
#   docker build -f docker/Dockerfile -t clipfix .
#   docker run --rm clipfix                 # the README's main job
FROM python:3.11-slim
WORKDIR /clipfix
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY sim sim
RUN pip install --no-cache-dir .
# The processes talk over zenoh on loopback inside the container by default.
CMD ["clipfix-demo"]
