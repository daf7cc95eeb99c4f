"""The playground: `gmt-play serve` — FastAPI + viser, live robot and reference, plots, controls."""
