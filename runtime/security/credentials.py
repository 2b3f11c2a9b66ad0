"""Per-identity credentials for Zenoh user/password authentication.

A folder of credentials holds, each file readable by its owner only (0600):

* ``passwords.txt``      the router's dictionary, one ``user:password`` line per identity;
* ``<identity>.json5``   a Zenoh config fragment with that identity's user and password
  (``transport.auth.usrpwd``), usable as ``--zenoh-config`` or through ``MRTA_CREDENTIALS``;
* ``router.json5``       the router's fragment: the dictionary and the generated ACL.

Passwords travel only in files: a child process is given the *path* of its file in
``MRTA_CREDENTIALS`` (the launcher and the supervisor set it per child from
``MRTA_CREDENTIALS_DIR``), never a password on a command line, where ``ps`` shows it.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrta.core.errors import InputError
from mrta.runtime.security.acl import build_acl

# The credentials file of this process (a Zenoh config fragment with user and password).
ENV_CREDENTIALS = "MRTA_CREDENTIALS"
# A folder with one ``<id>.json5`` per identity: the launcher gives each child its own file.
ENV_CREDENTIALS_DIR = "MRTA_CREDENTIALS_DIR"
DICTIONARY = "passwords.txt"
ROUTER_FILE = "router.json5"


def new_password() -> str:
    # URL-safe base64: never a ':' (the dictionary's separator) nor a newline.
    return secrets.token_urlsafe(24)


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to a file only its owner can read, created so from the start (no window)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT
    return path


def client_fragment(user: str, password: str) -> dict[str, Any]:
    return {"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}


@dataclass
class Credentials:
    """A folder of credentials for ``identities`` (user -> role) and linked ``routers``."""

    folder: Path
    site: str | None
    identities: dict[str, str]
    routers: tuple[str, ...] = ()

    @classmethod
    def create(
        cls,
        folder: str | Path,
        site: str | None,
        identities: Mapping[str, str],
        routers: Sequence[str] = (),
        passwords: Mapping[str, str] | None = None,
    ) -> Credentials:
        """Make a password for every identity and router and write every file."""
        folder = Path(folder).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o700)
        made = dict(passwords or {})
        for user in [*identities, *routers]:
            made.setdefault(user, new_password())
        write_private(folder / DICTIONARY, "".join(f"{u}:{made[u]}\n" for u in [*identities, *routers]))
        for user in [*identities, *routers]:
            write_private(folder / f"{user}.json5", json.dumps(client_fragment(user, made[user]), indent=2) + "\n")
        creds = cls(folder, site, dict(identities), tuple(routers))
        write_private(folder / ROUTER_FILE, json.dumps(creds.router_fragment(), indent=2) + "\n")
        return creds

    def router_fragment(self, dictionary: str | None = None) -> dict[str, Any]:
        return {
            "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary or str(self.folder / DICTIONARY)}}},
            "access_control": build_acl(self.site, self.identities, self.routers),
        }

    @property
    def router_config(self) -> Path:
        return self.folder / ROUTER_FILE

    def file(self, identity: str) -> Path:
        return self.folder / f"{identity}.json5"


def read_usrpwd(path: str | Path) -> tuple[str, str]:
    """User and password from a credentials file (any Zenoh JSON5 config with ``transport.auth.usrpwd``)."""
    import zenoh

    try:
        config = json.loads(str(zenoh.Config.from_file(str(path))))
    except Exception as exc:  # ZError for a missing or malformed file
        raise InputError(f"cannot read credentials {path}: {exc}") from None
    usrpwd = config.get("transport", {}).get("auth", {}).get("usrpwd", {})
    user, password = usrpwd.get("user"), usrpwd.get("password")
    if not user or not password:
        raise InputError(f"credentials {path}: transport.auth.usrpwd needs user and password")
    return str(user), str(password)


def credentials_for_child(identity: str, env: Mapping[str, str]) -> dict[str, str]:
    """The environment entry that hands a child its own credentials file, if a folder is set."""
    folder = env.get(ENV_CREDENTIALS_DIR)
    if not folder:
        return {}
    return {ENV_CREDENTIALS: str(Path(folder) / f"{identity}.json5")}
