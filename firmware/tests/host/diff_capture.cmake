# ctest (cmake -P): the fast-path oracle over the real capture, libsurvive's hmd.rec.gz,
# whose pulses write_pulses.py converts at test time (nothing large is committed).
#   -DREC=... -DPYTHON=... -DSRC=firmware/ -DOUT=pulses.bin -DREPLAY=diff_replay
# Prints "SKIP:" (the test's skip expression) when the recording or the binding is absent.
if(NOT EXISTS "${REC}")
  message("SKIP: ${REC} not found (CI keeps shared/ read-only beside the clone)")
  return()
endif()
if(NOT PYTHON)
  message("SKIP: no Python 3 to read the recording")
  return()
endif()
execute_process(
  COMMAND ${CMAKE_COMMAND} -E env PYTHONPATH=${SRC}/..
          ${PYTHON} ${SRC}/tests/host/write_pulses.py ${REC} ${OUT}
  OUTPUT_VARIABLE out ERROR_VARIABLE err RESULT_VARIABLE r)
if(r)
  if(err MATCHES "LibraryMissing|No module named")
    message("SKIP: lhtwin cannot read the recording here:\n${err}")
    return()
  endif()
  message(FATAL_ERROR "write_pulses.py failed:\n${err}")
endif()
string(REGEX MATCH "^([0-9]+) ([0-9]+) ([0-9]+)" m "${out}")
if(NOT m)
  message(FATAL_ERROR "write_pulses.py printed: ${out}")
endif()
execute_process(COMMAND ${REPLAY} pulses ${OUT} 48000000 ${CMAKE_MATCH_3} RESULT_VARIABLE r)
if(r)
  message(FATAL_ERROR "the fast and the reference build differ on ${REC}")
endif()
