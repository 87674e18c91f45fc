rigloc_library(features SOURCES sift.cc image_folder.cc DEPS rigloc::io opencv_core opencv_imgproc opencv_imgcodecs opencv_features2d)
target_include_directories(rigloc_features PUBLIC ${OpenCV_INCLUDE_DIRS})
