# A lab deployment: PostgreSQL, migrations, two web servers behind nginx (WebSocket
# upgrade, sticky by participant), and two training workers. No two processes share a
# directory: policy weights travel through the database (each process caches them on its
# own disk), so a worker may as well run on another host (`lfd-study worker --db URL`,
# `--device cuda` on a GPU host).
#   docker compose -f docker/compose.yaml up --build     (then http://localhost:8080)
# tests/docker/test_compose.py validates this file (`docker-compose config`) and runs the
# same topology as processes against a real PostgreSQL.
x-app: &app
  build: { context: .., dockerfile: docker/Dockerfile }
  environment: &app-env
    LFD_DATABASE_URL: postgresql+psycopg://lfd:lfd@db:5432/lfd_study
  depends_on:
    migrate: { condition: service_completed_successfully }

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: lfd
      POSTGRES_PASSWORD: lfd
      POSTGRES_DB: lfd_study
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U lfd -d lfd_study"]
      interval: 5s
      retries: 10
  migrate:
    build: { context: .., dockerfile: docker/Dockerfile }
    environment: *app-env
    command: ["lfd-study", "db", "upgrade"]
    depends_on:
      db: { condition: service_healthy }
  web1:
    <<: *app
    environment:
      <<: *app-env
      LFD_PUBLIC_BASE_URL: http://localhost:8080
      LFD_TRUSTED_PROXIES: '["*"]'
    command: ["lfd-study", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    volumes: ["web1-cache:/app/data"]
  web2:
    <<: *app
    environment:
      <<: *app-env
      LFD_PUBLIC_BASE_URL: http://localhost:8080
      LFD_TRUSTED_PROXIES: '["*"]'
    command: ["lfd-study", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    volumes: ["web2-cache:/app/data"]
  worker1:
    <<: *app
    command: ["lfd-study", "worker"]
    volumes: ["worker1-cache:/app/data"]
  worker2:
    <<: *app
    command: ["lfd-study", "worker"]
    volumes: ["worker2-cache:/app/data"]
  proxy:
    image: nginx:1.27
    volumes: ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    ports: ["8080:80"]
    depends_on: [web1, web2]
volumes:
  pgdata:
  web1-cache:
  web2-cache:
  worker1-cache:
  worker2-cache:
