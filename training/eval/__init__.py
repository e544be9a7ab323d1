"""Text-motion evaluation in the manner of Guo et al. (2022), trained on our own data.

- `model`: the contrastive evaluator (text encoder over frozen MiniLM tokens, motion encoder over
  263-d features without foot contacts) and its safetensors file (models/evaluator.safetensors).
- `metrics`: R-precision, FID, diversity, multimodality, MM-distance, foot skate, floor
  penetration, jitter.
- `clips`: evaluation clips (cache split or a folder laid out like the shared archive).
- `generation`: text-to-motion with the native engine or the PyTorch reference.
- `train_evaluator`: trains the evaluator (python -m training.eval.train_evaluator).
- `evaluation`: all of it for one model, the library behind the command training/evaluate.py;
  docs/evaluation.md explains the numbers.
"""
