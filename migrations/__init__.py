"""adlstate's Alembic migrations, shipped inside the package as adlstate._migrations."""
