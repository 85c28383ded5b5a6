"""Seeded generated clips with exact ground truth (test data and the generated suites), and the
`mtt-clip` command."""
