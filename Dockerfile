# The service image for docker-compose.yml. Same pinned environment as the README commands.
FROM python:3.11-slim
WORKDIR /app
COPY requirements.lock pyproject.toml README.md ./
RUN pip install --no-cache-dir -r requirements.lock
COPY . .
RUN pip install --no-cache-dir --no-deps -e .
# The embedded server refuses to run as root without its own user; in compose a real Postgres is used anyway.
RUN useradd --create-home react && chown -R react /app
USER react
EXPOSE 8000
CMD ["react-sg", "serve", "--host", "0.0.0.0", "--port", "8000"]
