# forklift-station: the station server with the robot process (simulated forklift by default).
#   docker build -t forklift-station .
#   docker run -p 8000:8000 -p 8001:8001 -v forklift-data:/data forklift-station
# The first admin token is printed in the log on first start (or set FORKLIFT_ADMIN_TOKEN).
# For a real CAN adapter: --network host (socketcan) and FORKLIFT_SIM=false FORKLIFT_CAN_INTERFACE=...
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/data/numba-cache \
    MPLCONFIGDIR=/tmp/matplotlib \
    FORKLIFT_HOST=0.0.0.0 \
    FORKLIFT_PORT=8000 \
    FORKLIFT_VISER_PORT=8001 \
    FORKLIFT_DATA_DIR=/data

RUN groupadd --gid 1000 forklift && useradd --uid 1000 --gid forklift --create-home forklift

WORKDIR /app
# Dependencies first, pinned to the versions CI passed with (constraints.txt, scripts/lock.py): this
# layer is rebuilt only when pyproject.toml or constraints.txt change, not on every code change.
COPY pyproject.toml constraints.txt ./
RUN python -c "import tomllib; print('\\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -c constraints.txt -r /tmp/requirements.txt && rm /tmp/requirements.txt
# Then the code. Editable install: the server finds migrations/, maps/ and web/ beside its package.
COPY README.md ./
COPY robot ./robot
COPY server ./server
COPY migrations ./migrations
COPY maps ./maps
COPY web ./web
RUN pip install --no-deps -e . && mkdir -p /data && chown forklift:forklift /data

USER forklift
VOLUME ["/data"]
EXPOSE 8000 8001

# Healthy when the API answers and the robot process is alive and publishing.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD python -c "import json, os, sys, urllib.request as u; url = 'http://127.0.0.1:%s/api/health' % os.environ.get('FORKLIFT_PORT', '8000'); sys.exit(0 if json.load(u.urlopen(url, timeout=4))['status'] == 'ok' else 1)"

CMD ["forklift", "serve"]
