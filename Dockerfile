# The operator console on the embedded emulated testbed, installed from the built wheel.
#   docker build -t snakebed .
#   docker run --rm -p 8000:8000 -p 8001:8001 -p 8080:8080 -e CONSOLE_TOKEN=<16+ chars> snakebed
# Real-time scheduling of the control loops (CONSOLE_REALTIME, on by default) needs, in a
# container, the capability and the limit to ask for it; without them the loops run as
# normal threads and the start-up banner says what was granted:
#   docker run --cap-add SYS_NICE --ulimit rtprio=99 ... snakebed

# Stage 1: the wheel, built from the source (the only stage that sees the checkout).
FROM python:3.11-slim AS wheel
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY planner ./planner
COPY console ./console
RUN python -m pip wheel --no-cache-dir --no-deps -w /dist .

# Stage 2: the runtime image.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 OPENBLAS_NUM_THREADS=1
RUN useradd --create-home --uid 10001 console
# The dependencies first, read from pyproject.toml alone: this layer is rebuilt only when
# the dependencies change, not when the source does.
COPY pyproject.toml /tmp/pyproject.toml
RUN python -c "import tomllib; p = tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies']))" > /tmp/requirements.txt \
 && python -m pip install --no-cache-dir -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt /tmp/pyproject.toml
# Then the package itself, from the wheel (non-editable; its dependencies are installed).
COPY --from=wheel /dist/ /tmp/dist/
RUN python -m pip install --no-cache-dir --no-deps /tmp/dist/snakebed-*.whl && rm -rf /tmp/dist
USER console
WORKDIR /home/console
EXPOSE 8000 8001 8080
# A non-loopback bind: the console refuses to start unless CONSOLE_TOKEN is set.
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=2).status != 200)"
CMD ["python", "-m", "console", "--host", "0.0.0.0"]
