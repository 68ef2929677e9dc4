# The workbench with PostgreSQL. `docker compose up` builds the app image,
# waits for the database, applies the Alembic migrations, then serves on :8000.
# The first start prints a bootstrap admin token in the app's log.
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: imulab
      POSTGRES_PASSWORD: imulab
      POSTGRES_DB: imulab
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U imulab -d imulab"]
      interval: 2s
      timeout: 3s
      retries: 30

  app:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      IMULAB_DATABASE_URL: postgresql+psycopg://imulab:imulab@db:5432/imulab
    command: ["sh", "-c", "imulab db upgrade && imulab serve --host 0.0.0.0 --port 8000"]
    ports:
      - "8000:8000"

volumes:
  pgdata:
