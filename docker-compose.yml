# The station with an external MQTT broker (Mosquitto from Debian's packages) and one service per
# forklift: the station server hosts FL-1, each further forklift runs only its vehicle side
# (`forklift robot`), as it would on the forklift's own computer. Not run in this project's CI.
#   docker compose up --build
# Each forklift process simulates its own world (they do not see each other yet). For production,
# give Mosquitto passwords and TLS (password_file, listener 8883 with certfile/keyfile) and use
# mqtts://user:password@mosquitto:8883 in FORKLIFT_MQTT_URL / --mqtt-url.
services:
  mosquitto:
    build:
      context: .
      dockerfile_inline: |
        FROM debian:bookworm-slim
        RUN apt-get update && apt-get install -y --no-install-recommends mosquitto \
            && rm -rf /var/lib/apt/lists/*
        RUN printf 'listener 1883 0.0.0.0\nallow_anonymous true\nlog_dest stdout\n' \
            > /etc/mosquitto/forklift.conf
        EXPOSE 1883
        CMD ["mosquitto", "-c", "/etc/mosquitto/forklift.conf"]
    ports:
      - "127.0.0.1:1883:1883"

  station:
    build: .
    depends_on: [mosquitto]
    environment:
      FORKLIFT_MQTT_URL: mqtt://mosquitto:1883
      FORKLIFT_ROBOT_SERIAL: FL-1
    ports:
      - "8000:8000"
      - "8001:8001"
    volumes:
      - forklift-data:/data

  forklift-2:
    build: .
    depends_on: [mosquitto]
    command: ["forklift", "robot", "--mqtt-url", "mqtt://mosquitto:1883", "--serial", "FL-2",
              "--start", "charger"]
    healthcheck:
      disable: true

volumes:
  forklift-data:
