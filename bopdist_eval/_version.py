"""The package version, in a module of its own so that low layers can name it without importing the
package top (which re-exports the API)."""

__version__ = "0.1.0"
