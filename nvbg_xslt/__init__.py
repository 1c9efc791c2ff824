"""NVBG-style XSLT rule stylesheets and the GWT data they are generated from (package data)."""
