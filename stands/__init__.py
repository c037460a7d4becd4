"""The registered stands, one module each holding its :class:`foundation.stand_registry.StandKind`.

Each is named in ``pyproject.toml`` under the entry-point group ``hil_rig.stands``; these modules import
nothing but the registry, so listing the stands costs nothing (the parts load on first use).
"""
