"""Recordings and reports: a run's bus messages in one MCAP file, and the pictures drawn from it.

``recorder`` writes a site's messages to an MCAP file Foxglove opens, reads them back, replays
them and turns them into a ``RunLog``; ``report`` draws a ``RunLog`` (from a recording or a
live run) into PNGs and one HTML page.
"""
