"""The router's ``access_control`` block, generated from the key policy (never hand-kept).

Everything is denied unless a rule allows it (``default_permission: "deny"``):

* every identity may subscribe to, query and watch the liveliness of every key of the
  site, and the router delivers (egress) everything of the site to it; a subscriber on
  the whole site may also ask every publisher's cache (``<site>/**/@adv/**``, read only);
* each role may put (and answer queries) only on the keys ``policy.KEY_POLICY`` gives it;
* heartbeats and liveliness tokens only under the identity's own id, readings and
  disturbances only under ``…/<region>/<identity>`` (``by`` keys): the key names the sender;
* a linked router (multi-host) may forward what the identities of the hosts behind it may
  put (``forwards``; ``mrta deploy init`` gives each link that), or, without that list,
  everything of the site.

Identities are told apart by their user name (``transport.auth.usrpwd``), linked routers
by their certificate's common name (mutual TLS). Zenoh's
advanced publishers keep their caches and detection tokens under ``<key>/@adv/…``, a
verbatim chunk that ``**`` does not cross, so each owned key is allowed with that suffix
too.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from mrta.runtime.keys import Keys
from mrta.runtime.security.policy import KEY_POLICY, key_methods

READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
EVERY_MESSAGE = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
ADV = "@adv/**"


def _keys(site: str | None) -> Keys:
    keys = Keys(site or "site")
    if site is None:
        keys.prefix = "mrta/*"  # one ACL for any site (a launch file without a world)
    return keys


def _with_adv(patterns: Sequence[str]) -> list[str]:
    return [p for k in patterns for p in (k, f"{k}/{ADV}")]


def build_acl(
    site: str | None,
    identities: Mapping[str, str],
    routers: Sequence[str] = (),
    forwards: Mapping[str, Collection[str]] | None = None,
) -> dict[str, Any]:
    """The ``access_control`` value for ``identities`` (user name -> role) and linked ``routers``.

    ``forwards`` (router -> the identities whose messages it may forward: those of the hosts
    behind it) gives each router link the rules of those identities and nothing more, so a
    compromised host's router can say only what its own identities may. Without it a linked
    router may forward everything of the site.
    """
    missing = [name for name in key_methods() if name not in KEY_POLICY]
    if missing:
        raise ValueError(f"runtime/security/policy.py: no policy for key(s) {', '.join(missing)}")
    keys = _keys(site)
    # Every key of the site, and the @adv keys of each kind spelled out: a ``**/@adv/**``
    # pattern was seen to stop a session's messages now and then (Zenoh 1.10's ACL).
    patterns = [getattr(keys, n)() for n in sorted(KEY_POLICY)]
    everything = [f"{keys.prefix}/**", *(f"{k}/{ADV}" for k in patterns)]
    # A subscriber on the whole site (recorder, Foxglove server) asks ``<prefix>/**/@adv/**``
    # for history, listens on ``…/@adv/pub/**`` for heartbeats and asks ``…/@adv/*/<zid>/…``
    # to recover. A rule admits a request only if it *includes* the request's key expression,
    # which no per-kind ``@adv`` rule does: without this one such a subscriber gets neither
    # history nor recovery. Read messages only, so no identity may put more for it.
    whole_site = f"{keys.prefix}/**/{ADV}"
    rules: list[dict[str, Any]] = [
        _rule("read", READ, "ingress", [*everything, whole_site]),
        _rule("deliver", EVERY_MESSAGE, "egress", everything),
        _rule("deliver-read", READ, "egress", [whole_site]),
    ]
    # A linked router is known by its certificate (mutual TLS), which both ends of the link
    # see; a user name only the accepting end sees.
    subjects: list[dict[str, Any]] = [{"id": f"user:{u}", "usernames": [u]} for u in sorted(identities)]
    subjects += [{"id": f"router:{r}", "cert_common_names": [r]} for r in sorted(routers)]
    linked = [f"router:{r}" for r in sorted(routers)]
    policies: list[dict[str, Any]] = [
        {"rules": ["read", "deliver", "deliver-read"], "subjects": [f"user:{u}" for u in sorted(identities)] + linked}
    ]

    def speaking_for(users: Collection[str]) -> list[str]:
        """The router links that forward what any of ``users`` says."""
        return [
            f"router:{r}" for r in sorted(routers) if forwards is not None and set(forwards.get(r, ())) & set(users)
        ]

    for role in sorted(set(identities.values())):
        members = [f"user:{u}" for u, r in sorted(identities.items()) if r == role]
        members += speaking_for([u for u, r in identities.items() if r == role])
        puts = [getattr(keys, n)() for n, p in KEY_POLICY.items() if not p.own and not p.by and role in p.put]
        replies = [getattr(keys, n)() for n, p in KEY_POLICY.items() if not p.own and role in p.reply]
        mine: list[str] = []
        if puts:
            # A publisher's cache (zenoh.ext) answers with samples of the key itself: reply too.
            rules.append(_rule(f"put:{role}", ["put", "reply"], "ingress", puts))
            # An advanced publisher answers from its cache and announces itself under @adv.
            adv = [f"{k}/{ADV}" for k in puts]
            rules.append(
                _rule(f"adv:{role}", ["put", "declare_queryable", "reply", "liveliness_token"], "ingress", adv)
            )
            mine += [f"put:{role}", f"adv:{role}"]
        if replies:
            rules.append(_rule(f"reply:{role}", ["declare_queryable", "reply"], "ingress", replies))
            mine.append(f"reply:{role}")
        if mine:
            policies.append({"rules": mine, "subjects": members})
    for user in sorted(identities):
        role = identities[user]
        own_puts = [
            getattr(keys, n)(user)
            for n, p in KEY_POLICY.items()
            if p.own and not p.token and (not p.put or role in p.put)
        ]
        own_tokens = [getattr(keys, n)(user) for n, p in KEY_POLICY.items() if p.own and p.token]
        rules.append(_rule(f"own-put:{user}", ["put"], "ingress", _with_adv(own_puts)))
        rules.append(_rule(f"own-token:{user}", ["liveliness_token"], "ingress", own_tokens))
        mine = [f"own-put:{user}", f"own-token:{user}"]
        # ``by`` keys of the user's role: any region, but only under its own name (recovered
        # keys: an advanced publisher, so its cache's replies and @adv keys as for ``put``).
        by = [getattr(keys, n)(by=user) for n, p in KEY_POLICY.items() if p.by and identities[user] in p.put]
        if by:
            rules.append(_rule(f"by:{user}", ["put", "reply"], "ingress", by))
            rules.append(
                _rule(
                    f"by-adv:{user}",
                    ["put", "declare_queryable", "reply", "liveliness_token"],
                    "ingress",
                    [f"{k}/{ADV}" for k in by],
                )
            )
            mine += [f"by:{user}", f"by-adv:{user}"]
        policies.append({"rules": mine, "subjects": [f"user:{user}", *speaking_for([user])]})
    if routers and forwards is None:
        rules.append(_rule("router-link", EVERY_MESSAGE, "ingress", everything))
        policies.append({"rules": ["router-link"], "subjects": linked})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": key_exprs}


def acl_json5(site: str | None, identities: Mapping[str, str], routers: Sequence[str] = ()) -> str:
    """The ACL as a Zenoh config file (``{access_control: …}``), ready to merge into a router's."""
    head = (
        "// Generated by `mrta deploy acl` from runtime/keys.py and runtime/security/policy.py.\n"
        "// Do not edit by hand: regenerate it when processes or keys change.\n"
    )
    return head + json.dumps({"access_control": build_acl(site, identities, routers)}, indent=2) + "\n"
