# The workbench as a lab server runs it: PostgreSQL, a migration step, API replicas
# behind a proxy, job workers and a station that owns the serial ports.
#
#   docker compose up            # then http://localhost:8000 ; the bootstrap admin
#                                # token is printed once in the log of "api"
#   docker compose up --scale api=4 --scale worker=3
#
# * db: PostgreSQL 16. Everything shares it: rows, job queue, and the pub/sub channel
#   (LISTEN/NOTIFY) that carries live data and procedure progress between processes.
# * migrate: applies the Alembic migrations once; the other services start after it.
# * api: `imulab serve --workers 2` per replica (so 2 replicas = 4 server processes),
#   stateless: any replica answers any request, live WebSockets included.
#   /api/ready is the health check; SIGTERM lets requests in flight finish (30 s).
# * proxy: nginx spreading requests and WebSockets over the api replicas.
# * worker: `imulab worker`, background jobs (noise analyses, long replays, certificates).
# * station: owns the devices. Here the simulated bench (--simulate); on a fixture host
#   run it there instead, e.g. `imulab station --name bench-3 --id-prefix bench3. --imu
#   /dev/ttyUSB0` with the port passed through (devices: ["/dev/ttyUSB0"]).
x-imulab: &imulab
  build: .
  image: imulab
  restart: unless-stopped
  environment: &env
    IMULAB_DATABASE_URL: postgresql+psycopg://imulab:imulab@db:5432/imulab
  depends_on: &after-migrate
    db:
      condition: service_healthy
    migrate:
      condition: service_completed_successfully

services:
  db:
    image: postgres:16
    restart: unless-stopped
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

  migrate:
    <<: *imulab
    restart: "no"
    depends_on:
      db:
        condition: service_healthy
    command: ["imulab", "db", "upgrade"]

  api:
    <<: *imulab
    command: ["imulab", "serve", "--workers", "2", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *env
      IMULAB_DEMOS: "0"
    deploy:
      replicas: 2
    expose:
      - "8000"
    stop_grace_period: 40s
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/ready', timeout=3)"]
      interval: 5s
      timeout: 5s
      retries: 12

  proxy:
    image: nginx:1.27-alpine
    restart: unless-stopped
    depends_on:
      api:
        condition: service_healthy
    configs:
      - source: nginx
        target: /etc/nginx/conf.d/default.conf
    ports:
      - "8000:8000"

  worker:
    <<: *imulab
    command: ["imulab", "worker"]
    deploy:
      replicas: 2
    stop_grace_period: 60s

  station:
    <<: *imulab
    command: ["imulab", "station", "--simulate", "--name", "station-1"]
    stop_grace_period: 20s

configs:
  nginx:
    content: |
      upstream imulab_api {
        server api:8000;
      }
      map $$http_upgrade $$connection_upgrade {
        default upgrade;
        ""      close;
      }
      server {
        listen 8000;
        client_max_body_size 32m;
        # A replay upload may be an hour of capture (IMULAB_MAX_UPLOAD_BYTES).
        location /api/replays/upload {
          client_max_body_size 256m;
          proxy_pass http://imulab_api;
          proxy_http_version 1.1;
          proxy_set_header Host $$host;
          proxy_set_header X-Request-ID $$request_id;
        }
        location / {
          proxy_pass http://imulab_api;
          proxy_http_version 1.1;
          proxy_set_header Host $$host;
          proxy_set_header X-Request-ID $$request_id;
          proxy_set_header Upgrade $$http_upgrade;
          proxy_set_header Connection $$connection_upgrade;
          proxy_read_timeout 3600s;
        }
      }

volumes:
  pgdata:
