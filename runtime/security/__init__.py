"""Security of a site's bus: who may say what, how each process proves who it is.

* ``policy``       which role may put, answer or hold a token on each key of ``runtime/keys.py``;
* ``acl``          the Zenoh ``access_control`` block generated from that policy;
* ``credentials``  per-identity user/password files and the router's password dictionary;
* ``certs``        a site CA and per-router/per-process certificates (mutual TLS);
* ``exposure``     the loopback-unless-told-otherwise check for listen endpoints;
* ``senders``      who sent a sample (its key), how old it is (our clock), and the receipts
                   a consumer answers a sensor with;
* ``trust``        defence in depth: re-verifying tasks before they are allocated or executed;
* ``site``         ``mrta deploy init``/``rotate``: each host's own secrets, in one folder.
"""
