"""`dtofsim ablate`: reproduce the simulation-component ablation for a sensor (DEPTHOR++ Table IV).

`config` (the strict TOML schema) · `shards` (training and test shards per variant, reused by
hash) · `runner` (train, select, evaluate; resumable) · `report` (results.csv/json/md/png).
"""
