"""Which daemon: the instance and the iceoryx2 root, read from the shared ehsd config file the
way every ehsd process reads them (docs/telemetry.md, "Where the files are")."""

import os
import re
from pathlib import Path
from typing import Optional, Tuple, Union

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from . import _layout as L

_INSTANCE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def load_toml(path: Path, what: str, error=ValueError) -> dict:
    """A TOML file as a dict; `error` names `what` and the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise error(f"{what} {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} {path}: not valid TOML: {e}") from None


def check_instance(instance: str) -> str:
    if not isinstance(instance, str) or not _INSTANCE.match(instance):
        raise ValueError(
            f"instance {instance!r}: must be 1 to 32 characters of A-Z a-z 0-9 _ - "
            "(it becomes part of the service names)"
        )
    return instance


def resolve(
    instance: Optional[str] = None,
    config: Union[str, os.PathLike, None] = None,
    root: Union[str, os.PathLike, None] = None,
) -> Tuple[str, Optional[str]]:
    """(instance, root): an explicit argument wins; else ``[telemetry] instance`` of `config`
    (default "axis1"); the root is `root`, else ``$EHSD_IPC_ROOT`` if set and not empty, else
    ``[telemetry] root_path``, else None (iceoryx2's own root, /tmp/iceoryx2/ by default)."""
    telemetry = {}
    if config is not None:
        path = Path(config)
        doc = load_toml(path, "config")
        telemetry = doc.get("telemetry", {})
        if not isinstance(telemetry, dict):
            raise ValueError(f"config {path}: telemetry must be a table ([telemetry])")
    inst = instance if instance is not None else telemetry.get("instance", L.DEFAULT_INSTANCE)
    check_instance(inst)
    if root is not None:
        chosen, what = str(root), "root"
    elif os.environ.get(L.ROOT_ENV):
        chosen, what = os.environ[L.ROOT_ENV], L.ROOT_ENV
    elif telemetry.get("root_path") is not None:
        chosen, what = str(telemetry["root_path"]), "telemetry.root_path"
    else:
        return inst, None
    if not os.path.isabs(chosen):
        raise ValueError(f"{what} {chosen}: must be absolute")
    return inst, chosen
