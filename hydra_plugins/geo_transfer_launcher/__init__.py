"""geo_transfer's Hydra launcher plugins (see skip_completed.py)."""
