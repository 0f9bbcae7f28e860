"""The station server: FastAPI app, SQLite persistence, 3-D view, robot supervisor, and the CLI."""
