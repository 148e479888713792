"""Data: raw recordings, synthetic recordings, manifests, samples."""
