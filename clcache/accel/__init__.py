"""Ray-triangle acceleration: the binned-SAH BVH builder (``bvh``, its worker processes in
``bvh_workers``), its 8-wide device nodes (``bvh8``) and ``Accel`` (upload and ray queries,
``accel``)."""
