"""The training recipes shipped with occworlds (data only): ``<recipe>/tokenizer.yaml`` and
``<recipe>/world-model.yaml``, listed and copied by ``occworlds recipes``."""
