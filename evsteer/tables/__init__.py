"""Paper tables and figures: specs in experiments/table/, runs from the MLflow store, files in results/."""
