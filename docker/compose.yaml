# exotutor with PostgreSQL behind a TLS reverse proxy. From the repository root:
#
#   openssl rand -hex 32 > docker/secrets/secret_key       # signs the login tokens
#   openssl rand -hex 24 > docker/secrets/db_password      # the database user's password
#   cp server.crt server.key docker/certs/                 # the hospital's certificate (PEM)
#   export EXOTUTOR_SERVER_NAME=exotutor.hospital.example  # the name in that certificate
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml exec app exotutor users add anna --role therapist
#   docker compose -f docker/compose.yaml exec app exotutor doctor
#
# Then https://$EXOTUTOR_SERVER_NAME/. Only the proxy publishes ports (443, and 80, which
# redirects); the app's port is on the compose network only, and the 3D view listens on the
# app's loopback (the dashboard relays it at /viewer/ behind the login). The database lives
# in the named volume "pgdata" (the server's own files in "appdata"); `docker compose down`
# keeps them, `down -v` deletes it. README, "Docker"; docs/server.md, "On a hospital network".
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
    networks:
      - back
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U exotutor -d exotutor"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  proxy:
    image: caddy:2
    depends_on:
      - app
    environment:
      EXOTUTOR_SERVER_NAME: ${EXOTUTOR_SERVER_NAME:-exotutor.hospital.example}
    volumes:
      - ./Caddyfile:/etc/caddy/Caddyfile:ro
      - ./certs:/certs:ro
    ports:
      - "443:443"
      - "80:80"
    networks:
      front:
        ipv4_address: 172.30.0.2  # the address the app believes forwarded headers from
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
      EXOTUTOR_ESTOP_PORT: "8001"  # the e-stop listener's own door (the proxy routes to it)
      EXOTUTOR_DATABASE_URL: postgresql+psycopg://exotutor@db:5432/exotutor
      EXOTUTOR_DATABASE_PASSWORD_FILE: /run/secrets/db_password
      EXOTUTOR_SECRET_KEY_FILE: /run/secrets/secret_key
      EXOTUTOR_PLANT: sim
      EXOTUTOR_BEHIND_PROXY: 172.30.0.2
      EXOTUTOR_TRUSTED_HOSTS: '["${EXOTUTOR_SERVER_NAME:-exotutor.hospital.example}"]'
    secrets:
      - secret_key
      - db_password
    volumes:
      - appdata:/var/lib/exotutor  # SQLite fallback, the e-stop latch, logs
    expose:
      - "8000"  # to the proxy only: no port of the app is published on the host
      - "8001"  # the e-stop's door, to the proxy only
    networks:
      - front
      - back
    # The loops share telemetry rings with the server in /dev/shm; SCHED_FIFO needs SYS_NICE
    # (without it a loop runs under the normal scheduler and says so in the log).
    shm_size: 256m
    cap_add:
      - SYS_NICE
    restart: unless-stopped

networks:
  front:  # the proxy and the app
    ipam:
      config:
        - subnet: 172.30.0.0/24
  back:  # the app and the database
    internal: true

volumes:
  pgdata:
  appdata:

secrets:
  secret_key:
    file: ./secrets/secret_key
  db_password:
    file: ./secrets/db_password
