"""Studies that outgrow one machine: workspace sweeps split into chunks (`sweep_chunks`), run
on Dask (`dask_runner`), the total orientation workspace (`orientation_sets`) and design
studies (`design_study`). Built on the compiled check of `cdpm_twin.model` (no ROS)."""
