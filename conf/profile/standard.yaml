# @package _global_
# The run whose numbers are evidence: the steps and seeds the other profiles set (for the embedded
# benchmark, conf/model/small.yaml's, fixed by the learning-curve pilot).
