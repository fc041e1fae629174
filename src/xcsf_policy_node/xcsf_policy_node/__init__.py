"""XCSF learning classifier system (rotating Gaussian conditions, RLS linear predictions) and the XCSF policy node."""
