"""Service of sdre-tune: REST API, study queue, workers and dashboard.

Built in the "Tuning service" issue; the only layer that knows FastAPI and SQLAlchemy.
"""
