class IntervalKernel: pass
