"""Paper tables and figures: specs in experiments/, runs from the MLflow store, files in results/."""
