"""Corr2Distrib (Brazi et al. 2025): a 6D pose distribution from 2D-3D correspondences."""
