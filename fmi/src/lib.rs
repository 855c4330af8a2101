//! qrm-fmi: the plant (and the shipped controllers) as FMI co-simulation FMUs.
