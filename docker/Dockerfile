# gaze-realizer server image. Build from the repository root:
#   docker build -f docker/Dockerfile -t gaze-realizer .
# Not built or run on the development machine (no Docker engine there): treat as untested.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY gaze ./gaze
COPY bml ./bml
COPY realizer ./realizer
COPY server ./server
COPY nvbg_xslt ./nvbg_xslt
RUN pip wheel --no-cache-dir --wheel-dir /wheels .

FROM python:3.11-slim
RUN useradd --system --uid 10001 --create-home realizer
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/* && rm -rf /wheels
USER realizer
ENV PYTHONUNBUFFERED=1
EXPOSE 8765
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
  CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8765/healthz', timeout=2)" || exit 1
# SIGTERM (docker stop) ends running blocks with interrupted feedback, then closes clients.
STOPSIGNAL SIGTERM
ENTRYPOINT ["gaze-realizer", "serve", "--host", "0.0.0.0", "--port", "8765"]
