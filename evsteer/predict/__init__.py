"""Replaying a trained run on a recording (``evsteer-predict``): source -> infer -> render, video -> outputs."""
