"""The configuration: frozen, validated models (:mod:`hexlink.config.models`) and the generated
reference (:mod:`hexlink.config.reference`). Built once in ``main()`` and passed down."""

from hexlink.config.models import *  # noqa: F403  (the public models and loaders)
from hexlink.config.models import __all__  # noqa: F401
