# exotutor with PostgreSQL. From the repository root:
#
#   openssl rand -hex 32 > docker/secrets/secret_key       # signs the login tokens
#   openssl rand -hex 24 > docker/secrets/db_password      # the database user's password
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml exec app exotutor users add anna --role therapist
#
# Then http://<server>:8000/ (3D view on 8080). The database lives in the named volume
# "pgdata" (the server's own files in "appdata"); `docker compose down` keeps them, `down -v` deletes it. README, "Docker".
name: exotutor

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_DB: exotutor
      POSTGRES_USER: exotutor
      POSTGRES_PASSWORD_FILE: /run/secrets/db_password
    secrets:
      - db_password
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U exotutor -d exotutor"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  app:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: exotutor:latest
    depends_on:
      db:
        condition: service_healthy
    environment:
      EXOTUTOR_MODE: production
      EXOTUTOR_HOST: 0.0.0.0
      EXOTUTOR_PORT: "8000"
      EXOTUTOR_DATABASE_URL: postgresql+psycopg://exotutor@db:5432/exotutor
      EXOTUTOR_DATABASE_PASSWORD_FILE: /run/secrets/db_password
      EXOTUTOR_SECRET_KEY_FILE: /run/secrets/secret_key
      EXOTUTOR_PLANT: sim
      EXOTUTOR_VISER_HOST: 0.0.0.0
      EXOTUTOR_VISER_PORT: "8080"
    secrets:
      - secret_key
      - db_password
    volumes:
      - appdata:/var/lib/exotutor  # SQLite fallback, the e-stop latch, logs
    ports:
      - "8000:8000"
      - "8080:8080"
    # The loops share telemetry rings with the server in /dev/shm; SCHED_FIFO needs SYS_NICE
    # (without it a loop runs under the normal scheduler and says so in the log).
    shm_size: 256m
    cap_add:
      - SYS_NICE
    restart: unless-stopped

volumes:
  pgdata:
  appdata:

secrets:
  secret_key:
    file: ./secrets/secret_key
  db_password:
    file: ./secrets/db_password
