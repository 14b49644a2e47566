# lfd-study: API server + worker image (CPU). Build from the repository root:
#   docker build -f docker/Dockerfile -t lfd-study .
FROM node:20-bookworm-slim AS frontend
WORKDIR /src/frontend
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY frontend/ ./
RUN npm run build

FROM python:3.11-slim-bookworm
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
# Point TORCH_INDEX_URL at a CPU-only wheel index to keep the image small; the version
# must match the pin in pyproject.toml.
ARG TORCH_INDEX_URL=""
RUN if [ -n "$TORCH_INDEX_URL" ]; then pip install --index-url "$TORCH_INDEX_URL" torch==2.13.0; fi
COPY pyproject.toml README.md constraints.txt ./
COPY server/ server/
COPY migrations/ migrations/
COPY alembic.ini ./
COPY study_protocols/ study_protocols/
# The versions `make test` passed with (constraints.txt: every dependency but torch, whose
# pin is pyproject's), not whatever the registry holds on the day the image is built.
RUN pip install -c constraints.txt .
COPY --from=frontend /src/frontend/dist frontend/dist
RUN useradd --create-home lfd && mkdir -p /app/data && chown lfd /app/data
USER lfd
EXPOSE 8000
CMD ["lfd-study", "serve", "--host", "0.0.0.0", "--port", "8000"]
