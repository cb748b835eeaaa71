# FindRosbagStorage: the reading half of ROS 1's rosbag (Debian: librosbag-storage-dev, which
# librosbag-dev pulls in), for the ROS 1 bag Sequence kind (src/core/bag_sequence.cpp).
#
# Debian's own CMake package (rosbag_storageConfig.cmake, catkin-generated) cannot be used:
# it calls find_package(pluginlib), whose Debian package is ROS 2's and fails to configure,
# and its rosbag_storage.pc requires a pluginlib.pc that does not exist. So the header and
# the libraries are found here directly. rosbag/bag.h includes pluginlib's class loader, whose
# headers live one folder deeper (/usr/include/<package>/<package>/...), hence the extra
# include folders.
#
# Defines RosbagStorage_FOUND and the imported target RosbagStorage::RosbagStorage.
find_path(RosbagStorage_INCLUDE_DIR rosbag/bag.h)
find_library(RosbagStorage_LIBRARY rosbag_storage)
find_library(RosbagStorage_ROSTIME_LIBRARY rostime)
find_library(RosbagStorage_CPP_COMMON_LIBRARY cpp_common)
find_library(RosbagStorage_SERIALIZATION_LIBRARY roscpp_serialization)
set(_rosbag_extra_dirs)
set(_rosbag_missing)
foreach(pkg pluginlib class_loader rcpputils rcutils ament_index_cpp)
  find_path(RosbagStorage_${pkg}_DIR ${pkg} PATH_SUFFIXES ${pkg} NO_CACHE)
  if(RosbagStorage_${pkg}_DIR)
    list(APPEND _rosbag_extra_dirs ${RosbagStorage_${pkg}_DIR})
  else()
    list(APPEND _rosbag_missing ${pkg})
  endif()
endforeach()

include(FindPackageHandleStandardArgs)
find_package_handle_standard_args(RosbagStorage
  REQUIRED_VARS RosbagStorage_LIBRARY RosbagStorage_INCLUDE_DIR RosbagStorage_ROSTIME_LIBRARY
                RosbagStorage_CPP_COMMON_LIBRARY RosbagStorage_SERIALIZATION_LIBRARY
  REASON_FAILURE_MESSAGE "install Debian's librosbag-storage-dev (bash scripts/install-deps.sh)")
if(_rosbag_missing)
  message(FATAL_ERROR "FindRosbagStorage: rosbag/bag.h needs the headers of ${_rosbag_missing} "
                      "(Debian: pluginlib-dev and what it depends on)")
endif()

if(RosbagStorage_FOUND AND NOT TARGET RosbagStorage::RosbagStorage)
  add_library(RosbagStorage::RosbagStorage UNKNOWN IMPORTED)
  set_target_properties(RosbagStorage::RosbagStorage PROPERTIES
    IMPORTED_LOCATION ${RosbagStorage_LIBRARY}
    INTERFACE_INCLUDE_DIRECTORIES "${RosbagStorage_INCLUDE_DIR};${_rosbag_extra_dirs}"
    INTERFACE_LINK_LIBRARIES "${RosbagStorage_SERIALIZATION_LIBRARY};${RosbagStorage_ROSTIME_LIBRARY};${RosbagStorage_CPP_COMMON_LIBRARY}")
endif()
mark_as_advanced(RosbagStorage_INCLUDE_DIR RosbagStorage_LIBRARY RosbagStorage_ROSTIME_LIBRARY
                 RosbagStorage_CPP_COMMON_LIBRARY RosbagStorage_SERIALIZATION_LIBRARY)
