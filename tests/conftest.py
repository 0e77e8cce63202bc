"""Test-wide settings: offline model hubs and no albumentations update check (the brief: the Makefile and
the tests set both), for `pytest` run directly as well as through `make test`."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
