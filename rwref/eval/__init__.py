"""The paper's metrics and tables (Tables 1-3).

    occupancy_metrics.py  Occ3D mIoU inside mask_camera; OccWorld's forecasting mIoU and IoU
    planning_metrics.py   L2 at 1/2/3 s and ST-P3 collision rates
    baselines.py          Copy&Paste and constant velocity
    tables.py, paper_tables.py   the Markdown tables, with the paper's rows beside ours
"""
