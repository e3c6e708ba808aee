"""The league database and what it keeps: the engine and its sessions (`db`), the tables
(`models`) and their Alembic migrations (`migrations`), policies, populations and meta-strategies
(`registry`), results (`results`), the job queue (`jobs`), file locations as the database stores
them (`locations`, `relocate`, `replay_files`), and the errors of a lookup (`errors`)."""
