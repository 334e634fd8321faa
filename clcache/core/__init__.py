"""What every stage shares: the OpenCL device and program builds (``device``), the layouts
host and kernels agree on (``layouts``), parameter checks, image files and progress bars."""
