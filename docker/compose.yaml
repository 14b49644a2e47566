# A study deployment on one host: PostgreSQL, the web server, and one training worker.
#   docker compose -f docker/compose.yaml up --build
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
    environment:
      LFD_DATABASE_URL: postgresql+psycopg://lfd:lfd@db:5432/lfd_study
    command: ["lfd-study", "db", "upgrade"]
    depends_on:
      db: { condition: service_healthy }
  web:
    build: { context: .., dockerfile: docker/Dockerfile }
    environment:
      LFD_DATABASE_URL: postgresql+psycopg://lfd:lfd@db:5432/lfd_study
      LFD_START_WORKER: "false"
    ports: ["8000:8000"]
    volumes: ["policies:/app/data"]
    depends_on:
      migrate: { condition: service_completed_successfully }
  worker:
    build: { context: .., dockerfile: docker/Dockerfile }
    environment:
      LFD_DATABASE_URL: postgresql+psycopg://lfd:lfd@db:5432/lfd_study
    command: ["lfd-study", "worker"]
    volumes: ["policies:/app/data"]
    depends_on:
      migrate: { condition: service_completed_successfully }
volumes:
  pgdata:
  policies:
