"""Vision towers pretrained on the world's own renders: the tower's config (`configuration`), the
pretraining wrapper with its dense heads (`modeling`), and the tower written out as a stock Hugging
Face model directory (`export`)."""
