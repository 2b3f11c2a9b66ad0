"""mrta-hello: the smallest plugin package that provides one thing of each kind."""
