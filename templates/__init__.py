"""Jinja prompt templates shipped with pcframework (installed as pcframework.templates)."""
