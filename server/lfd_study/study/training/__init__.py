"""Policies and the jobs that train and evaluate them: the queue, policy rows, training
requests, weights files and the learning backends. Below the features (which request
training), above the kernel; the worker that runs the jobs is :mod:`lfd_study.study.worker`."""
