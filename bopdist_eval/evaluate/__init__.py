"""The protocols and runs: targets, BOP'19 scores (bop19), BOP'24 6D-detection scores (bop24, with
the MSSD/MSPD error matrices it shares in pose_errors), distribution scores (distribution),
multi-file scoring (runner), the eval harness that hands a method its context and writes the run
folder (harness) with its per-instance records (records), and parameter sweeps (sweep). Methods are
reached through bopdist_eval.api's registry only."""
