# The workbench image. Installed editable from the source tree because the
# migrations/ and frontend/ folders are served from beside the package.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend backend
COPY frontend frontend
COPY migrations migrations
RUN pip install --no-cache-dir -e .
EXPOSE 8000
CMD ["sh", "-c", "imulab db upgrade && imulab serve --host 0.0.0.0 --port 8000"]
