"""mrta core: pure logic, no I/O."""
