"""The occworlds model zoo: ``catalogue.json`` and the bundled weights under ``weights/``. Data only;
read it through :mod:`occworlds.zoo` (``occworlds zoo list``)."""
