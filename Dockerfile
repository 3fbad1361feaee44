# The service image for docker-compose.yml: the runtime subset of the pinned environment, no test tools.
# three.js for the viewer's 3D tab, exactly as package-lock.json pins it (npm in a throw-away stage).
FROM node:22-slim AS three
WORKDIR /build
COPY package.json package-lock.json ./
RUN npm ci --ignore-scripts --no-audit --no-fund

FROM python:3.11-slim
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /app
COPY requirements-runtime.lock ./
# torch from PyTorch's CPU-only index first: PyPI's default torch wheel is the multi-GB CUDA build. The lock's
# torch==2.13.0 is then already satisfied by 2.13.0+cpu.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install -r requirements-runtime.lock
COPY pyproject.toml README.md ./
COPY matcher matcher
COPY graph_store graph_store
COPY service service
COPY clients clients
COPY lab lab
COPY migrations migrations
RUN pip install --no-deps ./clients .
COPY --from=three /build/node_modules/three /app/three
ENV REACT_VIEWER_THREE_DIR=/app/three
# The state directory (admin.token, trained models) belongs to the unprivileged user that runs the service.
RUN useradd --create-home react && mkdir -p /app/var && chown react:react /app/var
USER react
ENV REACT_STATE_DIR=/app/var
VOLUME /app/var
EXPOSE 8000
CMD ["react-sg", "serve", "--host", "0.0.0.0", "--port", "8000"]
