# Builds the example harness of every controller generated in this directory:
#     make            (or: make CC=arm-none-eabi-gcc CFLAGS=... for the controller sources)
# Each controller P adds its rule in P.mk; the firmware needs P.c, P_casadi.c, -lm and,
# for the NMPC, daqp (its headers and libdaqpstat.a ship in the casadi Python package,
# CASADI_DIR below, written by the generator; override: make CASADI_DIR=...).
CC ?= cc
CFLAGS ?= -O2 -std=c99
CASADI_DIR ?= ${casadi_dir}
.PHONY: all
all:
include $$(wildcard *.mk)
