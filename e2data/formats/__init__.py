"""On-disk formats shared by importers and exporters (LeRobot v3 datasets, MP4 video through PyAV).

Modules here import pyarrow / av lazily inside functions where they are heavy, and never the store."""
