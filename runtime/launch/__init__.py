"""The launch files shipped with mrta (package data: ``default.toml`` is what ``mrta run`` starts)."""
