"""The marked-clip benchmark's own code: cutting its sequences out of make data's videos."""
