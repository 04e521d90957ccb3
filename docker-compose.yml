# sdre-tune on PostgreSQL, with as many workers as you like:
#   docker compose up -d --scale worker=8
# The API (and dashboard) is on http://localhost:8000; workers may also run on other
# machines: `sdre-tune worker --db postgresql://sdre:<password>@<this host>:5432/sdre`.
# Set POSTGRES_PASSWORD (and SDRE_TUNE_API_TOKEN to protect mutating requests) in a .env file.
name: sdre-tune

x-sdre-env: &sdre-env
  SDRE_TUNE_DB: postgresql://sdre:${POSTGRES_PASSWORD:-sdre}@postgres:5432/sdre
  SDRE_TUNE_API_TOKEN: ${SDRE_TUNE_API_TOKEN:-}
  SDRE_TUNE_LEASE_SECONDS: ${SDRE_TUNE_LEASE_SECONDS:-60}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: sdre
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-sdre}
      POSTGRES_DB: sdre
    command: ["postgres", "-c", "max_connections=300"]
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U sdre -d sdre"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  api:
    build: .
    image: sdre-tune:latest
    environment: *sdre-env
    # The API only: the workers are their own service, scaled on their own.
    command: ["sdre-tune", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped

  worker:
    build: .
    image: sdre-tune:latest
    environment: *sdre-env
    command: ["sdre-tune", "worker"]
    depends_on:
      postgres:
        condition: service_healthy
      api:
        condition: service_started
    # SIGTERM lets a worker finish its trial; give it time before SIGKILL.
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  pgdata:
