# The operator console on the embedded emulated testbed.
#   docker build -t snakebed .
#   docker run --rm -p 8000:8000 -p 8001:8001 -p 8080:8080 -e CONSOLE_TOKEN=<16+ chars> snakebed
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 OPENBLAS_NUM_THREADS=1
RUN useradd --create-home --uid 10001 console
WORKDIR /app
COPY --chown=console:console . /app
# The same install step CI runs (.ci/run), without the test extra.
RUN python -m pip install --no-cache-dir -e .
USER console
EXPOSE 8000 8001 8080
# A non-loopback bind: the console refuses to start unless CONSOLE_TOKEN is set.
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=2).status != 200)"
CMD ["python", "-m", "console", "--host", "0.0.0.0"]
